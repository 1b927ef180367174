"""bimloc.import_ifc through bpy.ops: objects per body product, collections by spatial structure, GUIDs,
shared meshes and materials, world positions (1 mm against ifcopenshell), false origin, re-import in
place, options, cancellation, bad input leaving the scene unchanged, the import-ifc batch command."""

import json
from pathlib import Path

import numpy as np
import pytest

from bimloc_addon import cli
from bimloc_addon.bim.sample_ifc import SITE_ORIGIN_M, write_bad_ifc_files, write_sample_ifc

pytestmark = pytest.mark.blender

SHARED_IFC = ["AC20-FZK-Haus.ifc", "duplex.ifc", "IfcOpenHouse_IFC4.ifc", "House.ifc", "SmallModelIfc2x3.ifc"]
SKIPPED = ("IfcSpace", "IfcOpeningElement")


@pytest.fixture(scope="module")
def sample(tmp_path_factory):
    path = tmp_path_factory.mktemp("ifc") / "sample.ifc"
    return path, write_sample_ifc(path)


@pytest.fixture(scope="module")
def synthetic_ifc(synth_corridor_small):
    """The synth corridor's model.ifc (session fixture from tests/conftest.py)."""
    return Path(synth_corridor_small) / "model.ifc"


def ifcopenshell_truth(path, n_world=40):
    """ifcopenshell's own view: the GlobalIds of products with a Model Body or Facetation representation,
    and {GlobalId: world vertices (float64)} for up to ``n_world`` of them spread over the file (every
    class represented), triangulated in world coordinates by ifcopenshell's iterator."""
    import ifcopenshell
    import ifcopenshell.geom
    import ifcopenshell.util.representation as ur

    from bimloc_addon.bim.model import repair_derived_placeholders

    f = ifcopenshell.open(str(path))
    repair_derived_placeholders(f, path)  # House.ifc: without it ifcopenshell 0.9 triangulates 51 of 134

    def body(p):
        return (
            ur.get_representation(p, "Model", "Body")
            or ur.get_representation(p, "Model", "Facetation")
            or any(
                r.RepresentationIdentifier in ("Body", "Facetation")
                and r.ContextOfItems.ContextType == "Model"
                for r in p.Representation.Representations
            )
        )

    products = [
        p
        for p in f.by_type("IfcProduct")
        if getattr(p, "Representation", None) is not None and not any(p.is_a(c) for c in SKIPPED) and body(p)
    ]
    by_class = {}
    for p in products:
        by_class.setdefault(p.is_a(), []).append(p)
    picked = [ps[0] for ps in by_class.values()] + products[:: max(1, len(products) // n_world)]
    settings = ifcopenshell.geom.settings()
    settings.set("use-world-coords", True)
    it = ifcopenshell.geom.iterator(settings, f, 2, include=list({p.id(): p for p in picked}.values()))
    world = {}
    if it.initialize():
        while True:
            shape = it.get()
            world[shape.guid] = np.frombuffer(shape.geometry.verts_buffer, dtype=np.float64).reshape(-1, 3)
            if not it.next():
                break
    return {p.GlobalId for p in products}, world, f


def imported(bpy, path):
    return [
        o
        for o in bpy.data.objects
        if o.get("ifc_file") == str(Path(path).resolve()) or o.get("ifc_file") == str(path)
    ]


def check_import(bpy, addon, scene, path, failing=()):
    products, world, f = ifcopenshell_truth(path)
    assert bpy.ops.bimloc.import_ifc(filepath=str(path)) == {"FINISHED"}
    objs = imported(bpy, path)
    # One object per product with a body (``failing``: those that cannot be triangulated), by GlobalId.
    assert sorted(o["ifc_guid"] for o in objs) == sorted(products - set(failing))
    assert set(failing) <= products and not set(failing) & set(world)
    by_guid = {o["ifc_guid"]: o for o in objs}
    for guid, obj in by_guid.items():
        p = f.by_guid(guid)
        assert obj["ifc_class"] == p.is_a() and obj["ifc_name"] == (p.Name or "")
        # Collections mirror the spatial structure up to the project, linked under the scene.
        (coll,) = obj.users_collection
        chain = [coll]
        while True:
            parents = [c for c in bpy.data.collections if chain[-1].name in c.children]
            if not parents:
                break
            chain.append(parents[0])
        assert chain[-1]["ifc_class"] == "IfcProject" and chain[-1].name in scene.collection.children
        storeys = [c for c in chain if c["ifc_class"] == "IfcBuildingStorey"]
        assert obj["ifc_storey"] == (storeys[0]["ifc_name"] if storeys else "")
        spatial = f.by_type("IfcSpatialStructureElement") + f.by_type("IfcProject")
        assert {c["ifc_guid"] for c in chain} <= {e.GlobalId for e in spatial}
        # Vertices in Blender + false origin agree with ifcopenshell's world triangulation to 1 mm.
        if guid in world and len(world[guid]):
            mine = addon.operators.convert.mesh_world_vertices(obj, scene)
            assert np.abs(mine.min(0) - world[guid].min(0)).max() < 1e-3, guid
            assert np.abs(mine.max(0) - world[guid].max(0)).max() < 1e-3, guid
    # Products sharing a representation share a mesh; each surface style is one material.
    meshes = {o.data.name for o in objs}
    assert len(meshes) <= len(objs)
    mats = [m for o in objs for m in o.data.materials]
    assert len({m.name for m in mats}) == len({m["ifc_style"] for m in mats})
    return objs, world, products


@pytest.mark.parametrize("name", SHARED_IFC)
def test_import_shared_files(bpy_scene, addon, shared_data, name):
    import bpy

    objs, _, products = check_import(bpy, addon, bpy_scene, shared_data / "ifc" / name)
    assert len(objs) == len(products)  # every product with a body became an object


def test_import_synthetic(bpy_scene, addon, synthetic_ifc):
    import bpy

    check_import(bpy, addon, bpy_scene, synthetic_ifc)


def test_sample_shared_meshes_materials_false_origin(bpy_scene, addon, sample):
    import bpy

    path, truth = sample
    objs, _, _ = check_import(bpy, addon, bpy_scene, path, failing=truth["_failing"])
    columns = [o for o in objs if o["ifc_guid"] in truth["_shared"]]
    assert len(columns) == 6 and len({o.data.name for o in columns}) == 1  # one mesh for six columns
    assert len({o.data.name for o in objs}) == len(objs) - 5
    assert sorted(m.name for m in bpy.data.materials if m.get("ifc_style")) == [
        "Concrete",
        "Plaster",
        "Steel",
    ]
    origin = np.array(bpy_scene["bimloc_false_origin"])
    site = np.array(SITE_ORIGIN_M)  # far in x, y: Blender sees metres near 0; z = 210 m needs no offset
    assert np.abs(origin[:2] - site[:2]).max() < 10.0 and origin[2] == 0.0
    for o in objs:
        assert np.abs(np.array(o.matrix_world.translation)[:2]).max() < 50.0
        lo, hi = truth[o["ifc_guid"]]["bounds_m"]
        w = addon.operators.convert.mesh_world_vertices(o, bpy_scene)
        assert np.abs(w.min(0) - lo).max() < 1e-3 and np.abs(w.max(0) - hi).max() < 1e-3
    assert json.loads(bpy_scene["bimloc_georef"]) == {}
    names = {c.name for c in bpy.data.collections}
    assert {"IfcProject/Sample", "IfcSite/Site", "IfcBuilding/Building", "IfcBuildingStorey/Level 0"} <= names


def test_reimport_updates_in_place(bpy_scene, addon, sample):
    import bpy

    path, truth = sample
    assert bpy.ops.bimloc.import_ifc(filepath=str(path)) == {"FINISHED"}
    before = {o["ifc_guid"]: o.name for o in imported(bpy, path)}
    moved = bpy.data.objects[next(iter(before.values()))]
    moved.location.x += 5.0
    edited = next(o for o in imported(bpy, path) if o.data.users == 1 and o != moved)
    edited.data.vertices[0].co.z += 1.0  # a user's edit: re-import must not keep this mesh
    meshes = {o["ifc_guid"]: o.data.name for o in imported(bpy, path)}
    n_obj, n_coll, n_mat = len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.materials)
    assert bpy.ops.bimloc.import_ifc(filepath=str(path)) == {"FINISHED"}
    # Unchanged meshes are reused (same datablocks), the edited one is rebuilt from the file.
    again = {o["ifc_guid"]: o.data.name for o in imported(bpy, path)}
    assert {g: n for g, n in again.items() if g != edited["ifc_guid"]} == \
        {g: n for g, n in meshes.items() if g != edited["ifc_guid"]}
    assert again[edited["ifc_guid"]] != meshes[edited["ifc_guid"]]
    lo, hi = truth[edited["ifc_guid"]]["bounds_m"]
    w = addon.operators.convert.mesh_world_vertices(edited, bpy_scene)
    assert np.abs(w.max(0) - hi).max() < 1e-3
    after = {o["ifc_guid"]: o.name for o in imported(bpy, path)}
    assert after == before  # same objects, not duplicates
    assert (len(bpy.data.objects), len(bpy.data.collections), len(bpy.data.materials)) == (
        n_obj,
        n_coll,
        n_mat,
    )
    lo, _ = truth[moved["ifc_guid"]]["bounds_m"]
    w = addon.operators.convert.mesh_world_vertices(moved, bpy_scene)
    assert np.abs(w.min(0) - lo).max() < 1e-3  # the placement came back from the file
    assert len(bpy.data.meshes) == len({o.data.name for o in bpy.data.objects if o.type == "MESH"})


def test_reimport_recreates_deleted_objects_in_their_collections(bpy_scene, addon, sample):
    """Objects the user deleted come back on re-import, into the collection of an earlier import that
    still holds their storey, at the file's placement; the others are updated, not duplicated."""
    import bpy

    path, truth = sample
    assert bpy.ops.bimloc.import_ifc(filepath=str(path)) == {"FINISHED"}
    objs = imported(bpy, path)
    gone = {o["ifc_guid"]: (o.name, o.users_collection[0].name) for o in objs[::3]}
    for guid in gone:
        bpy.data.objects.remove(next(o for o in imported(bpy, path) if o["ifc_guid"] == guid))
    n_coll = len(bpy.data.collections)
    assert bpy.ops.bimloc.import_ifc(filepath=str(path)) == {"FINISHED"}
    again = {o["ifc_guid"]: o for o in imported(bpy, path)}
    assert len(again) == len(objs) and len(bpy.data.collections) == n_coll
    for guid, (name, coll) in gone.items():
        obj = again[guid]
        assert obj.name == name and [c.name for c in obj.users_collection] == [coll]
        lo, hi = truth[guid]["bounds_m"]
        w = addon.operators.convert.mesh_world_vertices(obj, bpy_scene)
        assert np.abs(w.min(0) - lo).max() < 1e-3 and np.abs(w.max(0) - hi).max() < 1e-3, name


def test_options_storey_filter_skip_and_merge(bpy_scene, addon, sample):
    import bpy

    path, truth = sample
    assert bpy.ops.bimloc.import_ifc(
        filepath=str(path), storeys="Level 1", skip_classes="IfcSpace,IfcColumn"
    ) == {"FINISHED"}
    objs = imported(bpy, path)
    assert {o["ifc_storey"] for o in objs} == {"Level 1"} and {o["ifc_class"] for o in objs} == {
        "IfcWall",
        "IfcSlab",
    }
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    assert bpy.ops.bimloc.import_ifc(filepath=str(path), merge_per_storey=True) == {"FINISHED"}
    merged = imported(bpy, path)
    assert sorted(o["ifc_name"] for o in merged) == ["Level 0", "Level 1"]
    for o in merged:
        guids = list(o["ifc_guids"])
        assert {truth[g]["storey"] for g in guids} == {o["ifc_name"]}
        attr = o.data.attributes["ifc_element"]
        owner = np.empty(len(o.data.polygons), dtype=np.int32)
        attr.data.foreach_get("value", owner)
        assert set(owner) == set(range(len(guids)))


def test_session_steps_and_cancel(bpy_scene, addon, sample):
    """The modal operator's step function: progress is reported, a cancel leaves nothing behind."""
    import bpy

    from bimloc_addon.errors import Cancelled

    session_cls = addon.operators.import_ifc.ImportSession
    seen = []
    before = {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "materials", "collections")}
    session = session_cls(bpy_scene, sample[0], progress=lambda d, t, m: seen.append((d, t, m)))
    steps = iter(range(1))  # cancel after the second step (mid-triangulation or building)
    with pytest.raises(Cancelled, match="unchanged"):
        session.run(cancelled=lambda: next(steps, None) is None)
    assert {k: len(getattr(bpy.data, k)) for k in before} == before
    session = session_cls(bpy_scene, sample[0], progress=lambda d, t, m: seen.append((d, t, m)))
    n = 0
    while session.step():
        n += 1
    assert n >= 3 and session.report["objects_created"] == 16
    assert any(m == "triangulating" for _, _, m in seen) and any(m == "building objects" for _, _, m in seen)


def test_report_counts(bpy_scene, addon, sample, tmp_path):
    """The batch command writes the .blend and a report that drops nothing silently."""
    import bpy

    path, truth = sample
    blend, report = tmp_path / "out" / "model.blend", tmp_path / "out" / "report.json"
    assert cli.main(["import-ifc", str(path), "--blend", str(blend), "--report", str(report)]) == 0
    rep = json.loads(report.read_text())
    assert rep["products_with_body"] == 17 and rep["objects_created"] == 16 and rep["meshes"] == 11
    assert [(f["guid"], f["ifc_class"]) for f in rep["failures"]] == [
        (truth["_failing"][0], "IfcBuildingElementProxy")
    ]
    assert rep["failures"][0]["reason"]
    assert rep["without_body"]["by_class"] == {"IfcAnnotation": 2}
    with bpy.data.libraries.load(str(blend)) as (src, dst):
        dst.objects = list(src.objects)
    assert len([o for o in dst.objects if o.get("ifc_guid")]) == 16
    for o in dst.objects:
        bpy.data.objects.remove(o)


def test_bad_input_changes_nothing(bpy_scene, addon, sample, tmp_path):
    import bpy

    for name, message in write_bad_ifc_files(tmp_path, sample[0]).items():
        before = {k: len(getattr(bpy.data, k)) for k in ("objects", "meshes", "materials", "collections")}
        with pytest.raises(RuntimeError, match=message) as info:
            bpy.ops.bimloc.import_ifc(filepath=str(tmp_path / name))
        assert name in str(info.value)
        assert {k: len(getattr(bpy.data, k)) for k in before} == before
        assert "bimloc_false_origin" not in bpy_scene
    assert cli.main(["import-ifc", str(tmp_path / "notes.ifc"), "--blend", str(tmp_path / "x.blend")]) == 1
    assert not (tmp_path / "x.blend").exists()


def test_bim_map_operator(bpy_scene, addon, sample, tmp_path):
    import bpy

    path, _ = sample
    assert bpy.ops.bimloc.import_ifc(filepath=str(path)) == {"FINISHED"}
    out = tmp_path / "MAP.ply"
    assert bpy.ops.bimloc.bim_map(out=str(out), density=20.0, storey="Level 0") == {"FINISHED"}
    assert out.exists() and (tmp_path / "MAP.elements.json").exists() and (tmp_path / "MAP.mesh.ply").exists()
    obj = bpy.data.objects["MAP"]
    w = addon.operators.convert.mesh_world_vertices(obj, bpy_scene)
    from bimloc_addon.bim.mapfile import read_map

    assert np.abs(w - read_map(out).points).max() < 1e-3


def _face_centroids_world(addon, obj, scene):
    """(triangles' centroids in the BIM frame, their normals in Blender) of a mesh object."""
    v, tris = addon.operators.convert.mesh_world_triangles(obj, scene)
    c = v[tris].mean(axis=1)
    n = np.cross(v[tris[:, 1]] - v[tris[:, 0]], v[tris[:, 2]] - v[tris[:, 0]])
    return c, n / np.linalg.norm(n, axis=1, keepdims=True)


def _inside(point, bounds, tol=1e-3):
    lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
    return bool(np.all(point >= lo - tol) and np.all(point <= hi + tol))


def test_identify_element_in_merged_and_per_product_imports(bpy_scene, addon, sample):
    """Identify Element by face index, by point and by ray reports the GlobalId, class and name of the
    element that the face belongs to (its centre lies in that element's true box), merged or not."""
    import bpy

    path, truth = sample
    assert bpy.ops.bimloc.import_ifc(filepath=str(path), merge_per_storey=True) == {"FINISHED"}
    origin = np.array(bpy_scene["bimloc_false_origin"])
    seen = set()
    for obj in imported(bpy, path):
        assert len(obj["ifc_names"]) == len(obj["ifc_guids"]) == len(obj["ifc_classes"])
        centres, normals = _face_centroids_world(addon, obj, bpy_scene)
        for face in np.linspace(0, len(obj.data.polygons) - 1, 12).astype(int):
            assert bpy.ops.bimloc.identify_element(object_name=obj.name, face_index=int(face)) == {"FINISHED"}
            got = json.loads(bpy_scene["bimloc_picked"])
            t = truth[got["guid"]]
            assert (got["ifc_class"], got["name"]) == (t["ifc_class"], t["name"])
            assert _inside(centres[face], t["bounds_m"]), (got, centres[face])
            seen.add(got["guid"])
            # The element's faces are selected, and only those.
            sel = np.empty(len(obj.data.polygons), dtype=bool)
            obj.data.polygons.foreach_get("select", sel)
            owner = np.empty(len(obj.data.polygons), dtype=np.int32)
            obj.data.attributes["ifc_element"].data.foreach_get("value", owner)
            assert np.array_equal(sel, owner == got["element"])
            assert bpy.context.view_layer.objects.active == obj
        # By point (Blender coordinates) and along a ray ending on the face from 5 cm off it.
        face = len(obj.data.polygons) // 2
        at = centres[face] - origin
        assert bpy.ops.bimloc.identify_element(use_location=True, location=tuple(at)) == {"FINISHED"}
        assert _inside(centres[face], truth[json.loads(bpy_scene["bimloc_picked"])["guid"]]["bounds_m"])
        start = at + 0.05 * normals[face]
        assert bpy.ops.bimloc.identify_element(use_ray=True, ray_origin=tuple(start),
                                               ray_direction=tuple(-normals[face])) == {"FINISHED"}
        assert _inside(centres[face], truth[json.loads(bpy_scene["bimloc_picked"])["guid"]]["bounds_m"])
    assert len(seen) >= 4
    # An object per product: the object is the element.
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    assert bpy.ops.bimloc.import_ifc(filepath=str(path)) == {"FINISHED"}
    wall = next(o for o in imported(bpy, path) if o["ifc_class"] == "IfcWall")
    centres, _ = _face_centroids_world(addon, wall, bpy_scene)
    at = centres[0] - np.array(bpy_scene["bimloc_false_origin"])
    assert bpy.ops.bimloc.identify_element(use_location=True, location=tuple(at)) == {"FINISHED"}
    got = json.loads(bpy_scene["bimloc_picked"])
    assert _inside(centres[0], truth[got["guid"]]["bounds_m"]) and got["element"] == -1
    # Bad input: a clear error, nothing picked.
    del bpy_scene["bimloc_picked"]
    with pytest.raises(RuntimeError, match="out of range"):
        bpy.ops.bimloc.identify_element(object_name=wall.name, face_index=10**6)
    with pytest.raises(RuntimeError, match="no IFC face within"):
        bpy.ops.bimloc.identify_element(use_location=True, location=(1e4, 1e4, 1e4))
    assert "bimloc_picked" not in bpy_scene


def test_reimport_merged_updates_in_place(bpy_scene, addon, sample):
    import bpy

    path, _ = sample
    assert bpy.ops.bimloc.import_ifc(filepath=str(path), merge_per_storey=True) == {"FINISHED"}
    before = sorted((o.name, o["ifc_guid"], len(o.data.polygons)) for o in imported(bpy, path))
    n = (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.collections))
    assert bpy.ops.bimloc.import_ifc(filepath=str(path), merge_per_storey=True) == {"FINISHED"}
    assert sorted((o.name, o["ifc_guid"], len(o.data.polygons)) for o in imported(bpy, path)) == before
    assert (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.collections)) == n
