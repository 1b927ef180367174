"""IFC loading (engine): counts against ifcopenshell's own, local + placement = world, failures listed,
the House.ifc '*' repair, bad input."""

import numpy as np
import pytest

from bimloc_addon.bim.model import DEFAULT_EXCLUDE, load_model
from bimloc_addon.bim.sample_ifc import SITE_ORIGIN_M, write_bad_ifc_files, write_sample_ifc
from bimloc_addon.errors import GeometryError, InputError

SHARED_IFC = ["AC20-FZK-Haus.ifc", "duplex.ifc", "IfcOpenHouse_IFC4.ifc", "House.ifc", "SmallModelIfc2x3.ifc"]


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    path = tmp_path_factory.mktemp("ifc") / "sample.ifc"
    return path, write_sample_ifc(path)


def ifcopenshell_body_products(path, exclude=DEFAULT_EXCLUDE) -> set[str]:
    """GlobalIds of products with a body: ifcopenshell.util.representation's Model/Body (or Facetation,
    as terrain is written) subcontext, or (exporters that use no subcontexts) such a representation in
    the Model context."""
    import ifcopenshell
    import ifcopenshell.util.representation as ur

    def body(p):
        if ur.get_representation(p, "Model", "Body") or ur.get_representation(p, "Model", "Facetation"):
            return True
        return any(
            r.RepresentationIdentifier in ("Body", "Facetation") and r.ContextOfItems.ContextType == "Model"
            for r in p.Representation.Representations
        )

    f = ifcopenshell.open(str(path))
    return {
        p.GlobalId
        for p in f.by_type("IfcProduct")
        if not any(p.is_a(c) for c in exclude) and getattr(p, "Representation", None) is not None and body(p)
    }


def test_sample_model_geometry(sample):
    path, truth = sample
    model = load_model(path)
    expected = {g for g in truth if not g.startswith("_")}
    assert {m.element.guid for m in model.meshes} == expected
    assert model.n_with_representation == len(expected) + len(truth["_failing"])
    assert [f["guid"] for f in model.failures] == truth["_failing"]
    assert model.failures[0]["reason"]  # the reason is given
    assert sorted(p["guid"] for p in model.without_body) == sorted(truth["_without_body"])
    for m in model.meshes:  # millimetres -> metres, local vertices placed by their float64 matrix
        lo, hi = truth[m.element.guid]["bounds_m"]
        w = m.world_vertices()
        assert np.abs(w.min(0) - lo).max() < 1e-6 and np.abs(w.max(0) - hi).max() < 1e-6
        assert m.element.storey == truth[m.element.guid]["storey"]
    columns = [m for m in model.meshes if m.element.guid in truth["_shared"]]
    assert len({m.geometry_id for m in columns}) == 1 and all(
        m.vertices is columns[0].vertices for m in columns
    )
    assert sorted(x["name"] for x in model.materials) == ["Concrete", "Plaster", "Steel"]
    assert [s for s, _ in model.storeys] == ["Level 0", "Level 1"]
    classes = {n.ifc_class for n in model.spatial.values()}
    assert classes == {"IfcProject", "IfcSite", "IfcBuilding", "IfcBuildingStorey"}
    lo, _ = model.world_bounds()
    assert np.abs(lo - (np.array(SITE_ORIGIN_M) - [0, 0, 0.2])).max() < 1e-6


def test_storey_filter_and_errors(sample):
    path, truth = sample
    model = load_model(path, storeys=["Level 1"])
    assert {m.element.storey for m in model.meshes} == {"Level 1"}
    with pytest.raises(InputError, match="no storey named"):
        load_model(path, storeys=["Attic"])


@pytest.fixture(scope="module")
def shared_models(shared_data):
    """Shared files loaded once per module (loading is the slow part)."""
    cache = {}

    def get(name, **kw):
        key = (name, tuple(sorted(kw.items())))
        if key not in cache:
            cache[key] = load_model(shared_data / "ifc" / name, **kw)
        return cache[key]

    return get


@pytest.mark.parametrize("name", SHARED_IFC)
def test_shared_files_match_ifcopenshell(shared_data, shared_models, name):
    """Every product ifcopenshell says has a body is triangulated (House.ifc thanks to the repair) and
    placing local vertices with the matrix reproduces ifcopenshell's world-coordinate triangulation."""
    import ifcopenshell
    import ifcopenshell.geom

    path = shared_data / "ifc" / name
    model = shared_models(name)
    expected = ifcopenshell_body_products(path)
    assert model.n_with_representation == len(expected)
    assert {m.element.guid for m in model.meshes} | {f["guid"] for f in model.failures} == expected
    assert not model.failures, model.failures[:3]
    f = ifcopenshell.open(str(path))
    settings = ifcopenshell.geom.settings()
    settings.set("use-world-coords", True)
    for m in model.meshes[:: max(1, len(model.meshes) // 25)]:
        try:
            world = np.asarray(
                ifcopenshell.geom.create_shape(settings, f.by_guid(m.element.guid)).geometry.verts
            )
        except RuntimeError:  # House.ifc without the in-memory repair
            continue
        world = world.reshape(-1, 3)
        mine = m.world_vertices()
        assert (
            np.abs(mine.min(0) - world.min(0)).max() < 1e-3
            and np.abs(mine.max(0) - world.max(0)).max() < 1e-3
        )


def test_house_failures_without_repair_are_listed(shared_models):
    """ifcopenshell 0.9.0.post1 fails on 83 of House.ifc's 134 body products because Renga writes '*'
    for optional names; without the repair they are failures with GlobalId, class and reason."""
    model = shared_models("House.ifc", repair=False)
    assert model.n_with_representation == 134
    assert len(model.failures) == 83 and len(model.meshes) == 51
    assert all(
        "does not match actual type <derived>" in f["reason"] and f["guid"] and f["ifc_class"]
        for f in model.failures
    )
    repaired = shared_models("House.ifc")
    assert len(repaired.meshes) == 134 and repaired.repaired_attributes["IfcArbitraryClosedProfileDef"] == 73


def test_annotations_are_not_failures(shared_models):
    model = shared_models("AC20-FZK-Haus.ifc")
    assert not model.failures
    assert {p["ifc_class"] for p in model.without_body} == {"IfcAnnotation"} and len(model.without_body) == 14


def test_bad_input(tmp_path, sample):
    for name, message in write_bad_ifc_files(tmp_path, sample[0]).items():
        with pytest.raises((InputError, GeometryError), match=message) as info:
            load_model(tmp_path / name)
        assert name in str(info.value)


@pytest.mark.parametrize("name", ["duplex.ifc", "AC20-FZK-Haus.ifc"])
def test_world_bounds_and_placements(shared_models, name):
    """world_bounds is the box of every geometry's local box corners placed by each of its matrices, and
    matrices() follows a mesh's matrix when it is replaced."""
    import copy

    model = copy.copy(shared_models(name))
    model.meshes = list(model.meshes)
    pick = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
    corners = np.vstack([
        (np.where(pick == 0, m.vertices.min(0), m.vertices.max(0)) @ m.matrix[:3, :3].T) + m.matrix[:3, 3]
        for m in model.meshes])
    lo, hi = model.world_bounds()
    assert np.abs(lo - corners.min(0)).max() < 1e-9 and np.abs(hi - corners.max(0)).max() < 1e-9
    assert any(np.abs(m.matrix[:3, :3] - np.diag(np.diag(m.matrix[:3, :3]))).max() > 0.1
               for m in model.meshes)  # the file places some geometry rotated
    assert np.array_equal(model.matrices(), model.placements)
    assert all(m.matrix.base is model.placements for m in model.meshes)
    moved = copy.copy(model.meshes[3])
    moved.matrix = moved.matrix.copy()
    moved.matrix[:3, 3] += [100.0, 0.0, 0.0]
    model.meshes[3] = moved
    assert model.matrices()[3, 0, 3] == moved.matrix[0, 3]
    assert model.world_bounds()[1][0] >= moved.matrix[0, 3]
