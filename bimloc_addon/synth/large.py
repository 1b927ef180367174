"""Preset ``large``: a 34-storey office block with >= 20,000 products, for import benchmarks (IFC only).

Written fast through ``file.create_entity`` (``f.createIfc...``) rather than one API call per product:
each element type (column, facade panel, window, partition, door, desk, chair) has one body, an
IfcRepresentationMap, and all products of the type share one IfcProductDefinitionShape that maps it (as
exporters do for families), each product with its own IfcLocalPlacement. Metres, IFC4, georeferenced
like the other presets; GlobalIds are name-based, so the same preset gives the same bytes.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from ..errors import InputError
from ..fileio import atomic_path
from ..progress import no_progress
from .ifc_write import HEADER_TIMESTAMP, MAP_CONVERSION, PROJECTED_CRS, guid_for
from .manifest import base_manifest, file_list, prepare_out, write_manifest

STOREY_HEIGHT = 3.6
SIZE_X, SIZE_Y, BAY = 48.0, 24.0, 4.0
# type: (ifc class, predefined type, (dx, dy, dz) box in the type's frame, metres)
TYPES = {
    "column": ("IfcColumn", "COLUMN", (0.4, 0.4, STOREY_HEIGHT - 0.25)),
    "facade": ("IfcWall", None, (BAY, 0.25, STOREY_HEIGHT - 0.25)),
    "window": ("IfcWindow", "WINDOW", (1.8, 0.08, 1.5)),
    "partition": ("IfcWall", "PARTITIONING", (BAY / 2, 0.12, STOREY_HEIGHT - 0.25)),
    "door": ("IfcDoor", "DOOR", (0.9, 0.05, 2.1)),
    "desk": ("IfcFurniture", "TABLE", (1.6, 0.8, 0.75)),
    "chair": ("IfcFurniture", "CHAIR", (0.5, 0.5, 0.9)),
}


def layout(storeys: int):
    """Yield (storey index, type, name, (x, y, z local), rotated 90 deg?) for every product."""
    nx, ny = int(SIZE_X / BAY), int(SIZE_Y / BAY)
    for s in range(storeys):
        for i in range(nx + 1):
            for j in range(ny + 1):
                yield s, "column", f"C{i:02d}{j:02d}", (i * BAY - 0.2, j * BAY - 0.2, 0.0), False
        for i in range(nx):
            for y, side in ((0.0, "S"), (SIZE_Y, "N")):
                yield s, "facade", f"F{side}{i:02d}", (i * BAY, y - 0.125, 0.0), False
                yield s, "window", f"W{side}{i:02d}", (i * BAY + 1.1, y - 0.04, 0.9), False
        for j in range(ny):
            for x, side in ((0.0, "W"), (SIZE_X, "E")):
                yield s, "facade", f"F{side}{j:02d}", (x + 0.125, j * BAY, 0.0), True
                yield s, "window", f"W{side}{j:02d}", (x + 0.04, j * BAY + 1.1, 0.9), True
        for i in range(nx):  # a corridor along y = 12 with office partitions and doors both sides
            for y0 in (SIZE_Y / 2 - 1.0, SIZE_Y / 2 + 1.0):
                for k in range(2):
                    yield (
                        s,
                        "partition",
                        f"P{i:02d}{k}{y0:.0f}",
                        (i * BAY + k * BAY / 2, y0 - 0.06, 0.0),
                        False,
                    )
                yield s, "door", f"D{i:02d}{y0:.0f}", (i * BAY + 1.5, y0 - 0.025, 0.0), False
        for i in range(nx):
            for j in range(ny):
                if j in (ny // 2 - 1, ny // 2):
                    continue  # the corridor bays
                for k in range(4):
                    x, y = i * BAY + 0.4 + (k % 2) * 1.8, j * BAY + 0.6 + (k // 2) * 1.8
                    yield s, "desk", f"T{i:02d}{j:02d}{k}", (x, y, 0.0), False
                    yield s, "chair", f"H{i:02d}{j:02d}{k}", (x + 0.55, y + 0.85, 0.0), False


DEFAULT_STOREYS = 34


def products_per_storey() -> int:
    """Products on one storey: the layout's elements plus the floor slab (620)."""
    return sum(1 for _ in layout(1)) + 1


def storeys_for(n_products: int) -> int:
    """Storeys giving at least ``n_products`` products."""
    per = products_per_storey()
    return max(1, -(-int(n_products) // per))


def write(out: Path, seed: int, small: bool = False, progress=no_progress,
          storeys: int | None = None) -> dict:
    """Write the large model into ``out``; returns the manifest. ``storeys``: how many (620 products
    each; default 34, ``small``: 2), for models of any size (162 storeys: 100,440 products). Stages: the
    IFC file and its contexts, the spatial tree, the products, model.ifc, the manifest."""
    out = prepare_out(out)
    n_storeys = int(storeys) if storeys else (2 if small else DEFAULT_STOREYS)
    if n_storeys < 1:
        raise InputError(f"--storeys must be at least 1 (got {n_storeys})")
    key = f"large/{n_storeys}"
    f, project, body = _new_file(key)
    origin = f.createIfcCartesianPoint((0.0, 0.0, 0.0))
    axes = tuple(f.createIfcDirection(v) for v in ((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)))
    identity = f.createIfcAxis2Placement3D(origin, None, None)
    levels = _spatial_tree(f, key, project, identity, n_storeys)
    counts = _products(f, key, body, identity, axes, levels, progress)
    f.header.file_name.time_stamp = HEADER_TIMESTAMP
    with atomic_path(out / "model.ifc") as tmp:
        f.write(str(tmp))
    manifest = base_manifest("large", seed, small)
    manifest.update(_manifest_fields(counts, levels))
    manifest["files"] = file_list(out, ["model.ifc"])
    write_manifest(out, manifest)
    return manifest


def _new_file(key: str):
    """An IFC4 file with the project, SI units, the Body context and the georeference."""
    import ifcopenshell
    import ifcopenshell.api.context
    import ifcopenshell.api.georeference
    import ifcopenshell.api.unit  # noqa: F401

    api = ifcopenshell.api
    f = ifcopenshell.file(schema="IFC4")
    project = f.createIfcProject(guid_for(f"{key}/project"), None, "BIMLoc office block")
    units = [
        api.unit.add_si_unit(f, unit_type=u)
        for u in ("LENGTHUNIT", "AREAUNIT", "VOLUMEUNIT", "PLANEANGLEUNIT")
    ]
    project.UnitsInContext = f.createIfcUnitAssignment(units)
    ctx = api.context.add_context(f, context_type="Model")
    body = api.context.add_context(
        f, context_type="Model", context_identifier="Body", target_view="MODEL_VIEW", parent=ctx
    )
    api.georeference.add_georeferencing(f, ifc_class="IfcMapConversion", name=PROJECTED_CRS["Name"])
    api.georeference.edit_georeferencing(f, projected_crs=PROJECTED_CRS, coordinate_operation=MAP_CONVERSION)
    return f, project, body


def _spatial_tree(f, key: str, project, identity, n_storeys: int) -> list:
    """Site, building and ``n_storeys`` storeys, aggregated under the project; returns the storeys."""
    site = f.createIfcSite(
        guid_for(f"{key}/site"), None, "Site", ObjectPlacement=f.createIfcLocalPlacement(None, identity)
    )
    building = f.createIfcBuilding(
        guid_for(f"{key}/building"),
        None,
        "Office block",
        ObjectPlacement=f.createIfcLocalPlacement(site.ObjectPlacement, identity),
    )
    f.createIfcRelAggregates(guid_for(f"{key}/agg/site"), None, None, None, project, [site])
    f.createIfcRelAggregates(guid_for(f"{key}/agg/building"), None, None, None, site, [building])
    storeys = []
    for s in range(n_storeys):
        pl = f.createIfcLocalPlacement(
            building.ObjectPlacement,
            f.createIfcAxis2Placement3D(f.createIfcCartesianPoint((0.0, 0.0, s * STOREY_HEIGHT)), None, None),
        )
        storeys.append(
            f.createIfcBuildingStorey(
                guid_for(f"{key}/storey/{s}"),
                None,
                f"Level {s:02d}",
                ObjectPlacement=pl,
                Elevation=s * STOREY_HEIGHT,
            )
        )
    f.createIfcRelAggregates(guid_for(f"{key}/agg/storeys"), None, None, None, building, storeys)
    return storeys


def _products(f, key: str, body, identity, axes: tuple, storeys: list, progress) -> Counter:
    """Every storey's products (one shared shape per type) and its floor slab, contained in the storey;
    returns the count per class. ``axes``: the Z, X and Y IfcDirections."""
    n_storeys = len(storeys)
    z_axis, x_axis, y_axis = axes
    shapes = {t: _shared_shape(f, body, identity, dims) for t, (_, _, dims) in TYPES.items()}
    contained: dict[int, list] = {s: [] for s in range(n_storeys)}
    counts: Counter = Counter()
    for s, t, name, (x, y, z), rot in layout(n_storeys):
        cls, predefined, _ = TYPES[t]
        place = f.createIfcAxis2Placement3D(
            f.createIfcCartesianPoint((x, y, z)), z_axis, y_axis if rot else x_axis
        )
        prod = f.create_entity(
            cls,
            GlobalId=guid_for(f"{key}/{s}/{name}"),
            Name=f"{name} L{s:02d}",
            ObjectPlacement=f.createIfcLocalPlacement(storeys[s].ObjectPlacement, place),
            Representation=shapes[t],
        )
        if predefined:
            prod.PredefinedType = predefined
        contained[s].append(prod)
        counts[cls] += 1
    for s in range(n_storeys):  # one floor slab per storey, its own body
        slab = f.createIfcSlab(
            guid_for(f"{key}/{s}/slab"),
            None,
            f"Floor slab L{s:02d}",
            ObjectPlacement=f.createIfcLocalPlacement(storeys[s].ObjectPlacement, identity),
            Representation=f.createIfcProductDefinitionShape(
                None, None, [_box_rep(f, body, (-0.3, -0.3, -0.25), (SIZE_X + 0.6, SIZE_Y + 0.6, 0.25))]
            ),
            PredefinedType="FLOOR",
        )
        contained[s].append(slab)
        counts["IfcSlab"] += 1
        progress(s + 1, n_storeys, f"storey {s + 1}/{n_storeys}")
    for s, prods in contained.items():
        f.createIfcRelContainedInSpatialStructure(
            guid_for(f"{key}/contains/{s}"), None, None, None, prods, storeys[s]
        )
    return counts


def _manifest_fields(counts: Counter, storeys: list) -> dict:
    """The large scene's own manifest entries (after ``base_manifest``)."""
    return {
        "model": {
            "file": "model.ifc",
            "schema": "IFC4",
            "units": "metre",
            "n_products": sum(counts.values()),
            "classes": dict(sorted(counts.items())),
            "storeys": [{"name": st.Name, "elevation_m": st.Elevation} for st in storeys],
            "shared_representations": {t: TYPES[t][0] for t in TYPES},
            "note": "products of one type share one IfcProductDefinitionShape (an IfcMappedItem of the "
            "type's IfcRepresentationMap); the seed does not change the model",
        },
        "georeference": {
            "ifc_class": "IfcMapConversion",
            "projected_crs": PROJECTED_CRS,
            "map_conversion": MAP_CONVERSION,
        },
        "deviations": [],
    }


def _box_rep(f, context, lo, size):
    profile = f.createIfcRectangleProfileDef(
        "AREA",
        None,
        f.createIfcAxis2Placement2D(
            f.createIfcCartesianPoint((lo[0] + size[0] / 2, lo[1] + size[1] / 2)), None
        ),
        size[0],
        size[1],
    )
    solid = f.createIfcExtrudedAreaSolid(
        profile,
        f.createIfcAxis2Placement3D(f.createIfcCartesianPoint((0.0, 0.0, lo[2])), None, None),
        f.createIfcDirection((0.0, 0.0, 1.0)),
        size[2],
    )
    return f.createIfcShapeRepresentation(context, "Body", "SweptSolid", [solid])


def _shared_shape(f, context, identity, dims):
    """IfcProductDefinitionShape mapping one IfcRepresentationMap of a box (min corner at the origin)."""
    rep_map = f.createIfcRepresentationMap(identity, _box_rep(f, context, (0.0, 0.0, 0.0), dims))
    item = f.createIfcMappedItem(
        rep_map,
        f.createIfcCartesianTransformationOperator3D(
            None, None, f.createIfcCartesianPoint((0.0, 0.0, 0.0)), None, None
        ),
    )
    return f.createIfcProductDefinitionShape(
        None, None, [f.createIfcShapeRepresentation(context, "Body", "MappedRepresentation", [item])]
    )
