"""Synthetic ``large`` preset: >= 20,000 products sharing type representations, fully imported."""

import json

import pytest

from bimloc_addon.bim.model import load_model
from bimloc_addon.synth.presets import generate


def test_large_model_has_20000_products_sharing_representations(tmp_path):
    import ifcopenshell

    m = generate("large", tmp_path / "large", seed=0)
    assert m["files"] == ["manifest.json", "model.ifc"]
    f = ifcopenshell.open(str(tmp_path / "large" / "model.ifc"))
    products = [p for p in f.by_type("IfcElement")]
    assert len(products) == m["model"]["n_products"] >= 20000
    assert len(f.by_type("IfcBuildingStorey")) == len(m["model"]["storeys"]) >= 20
    assert len(f.by_type("IfcMapConversion")) == 1
    shapes = {p.Representation.id() for p in products}
    assert len(shapes) < 100  # products of a type share one IfcProductDefinitionShape
    assert len({p.GlobalId for p in f.by_type("IfcRoot")}) == len(f.by_type("IfcRoot"))
    assert json.loads((tmp_path / "large" / "manifest.json").read_text())["preset"] == "large"


def test_small_large_model_imports_every_product(tmp_path):
    m = generate("large", tmp_path / "l", seed=0, small=True)
    model = load_model(tmp_path / "l" / "model.ifc")
    assert len(model.meshes) == m["model"]["n_products"] and not model.failures
    assert len({x.representation_id for x in model.meshes}) < len(model.meshes) / 10
    columns = [x for x in model.meshes if x.element.ifc_class == "IfcColumn"]
    v = columns[0].vertices
    assert abs((v.max(0) - v.min(0))[0] - 0.4) < 1e-6  # the mapped box, placed in world coordinates


def test_storeys_option_sizes_the_model(tmp_path):
    from bimloc_addon.errors import InputError
    from bimloc_addon.synth.large import products_per_storey, storeys_for

    m = generate("large", tmp_path / "one", seed=0, storeys=1)
    assert m["model"]["n_products"] == products_per_storey() and len(m["model"]["storeys"]) == 1
    n = storeys_for(100_000)
    assert n * products_per_storey() >= 100_000 > (n - 1) * products_per_storey()
    with pytest.raises(InputError, match="large preset only"):
        generate("corridor", tmp_path / "c", storeys=3)
