"""Write a synthetic ``World`` as IFC4 with ifcopenshell.api: project, georeferenced site, building,
storeys, products with box (extruded rectangle) bodies, openings, surface colours, deterministic GlobalIds.

Units are metres. The site carries an IfcMapConversion (``MAP_CONVERSION``) to a projected CRS, so the
file is georeferenced while the BIM frame (local engineering coordinates) stays near the origin.
Same world -> same bytes (GlobalIds are name-based UUIDs, the header time stamp is fixed).
"""

from __future__ import annotations

import uuid
from pathlib import Path

from ..fileio import atomic_path
from .world import Part, World

MAP_CONVERSION = {
    "Eastings": 691250.0,
    "Northings": 5335680.0,
    "OrthogonalHeight": 512.3,
    "XAxisAbscissa": 0.9659258262890683,
    "XAxisOrdinate": 0.25881904510252074,
    "Scale": 1.0,
}
PROJECTED_CRS = {"Name": "EPSG:25832", "Description": "ETRS89 / UTM zone 32N", "GeodeticDatum": "ETRS89"}
_NAMESPACE = uuid.UUID("6f1c1d2e-6b5e-4c1a-9d43-0b1a5e7c0001")
HEADER_TIMESTAMP = "2026-01-01T00:00:00"

# Surface colours (RGB 0..1) written as IfcSurfaceStyleShading; the renderer uses the same table.
KIND_RGB = {
    "wall": (0.80, 0.78, 0.73),
    "slab": (0.55, 0.55, 0.53),
    "floor": (0.36, 0.33, 0.30),
    "ceiling": (0.93, 0.93, 0.92),
    "door": (0.47, 0.30, 0.16),
    "window": (0.45, 0.58, 0.68),
    "column": (0.62, 0.62, 0.64),
    "stair": (0.50, 0.48, 0.46),
    "clutter": (0.62, 0.46, 0.27),
    "marker": (0.08, 0.08, 0.08),
    "cone": (0.95, 0.35, 0.05),
    "person": (0.20, 0.30, 0.55),
}


def guid_for(name: str) -> str:
    import ifcopenshell.guid

    return ifcopenshell.guid.compress(uuid.uuid5(_NAMESPACE, name).hex)


def write_ifc(world: World, path, seed_name: str = "") -> dict:
    """Write ``world`` to ``path``; sets every part's ``guid``; returns {guid: part name}."""
    import ifcopenshell.api as api
    import ifcopenshell.api.context
    import ifcopenshell.api.feature
    import ifcopenshell.api.geometry
    import ifcopenshell.api.georeference
    import ifcopenshell.api.project
    import ifcopenshell.api.root
    import ifcopenshell.api.style
    import ifcopenshell.api.unit  # noqa: F401

    f = api.project.create_file(version="IFC4")
    key = f"{world.name}/{seed_name}"
    project, body = _add_project(f, key, world.name)
    site, building, storeys = _add_spatial_structure(f, key, world, project)
    styles = _add_styles(f)
    contained: dict[int, list] = {i: [] for i in range(len(storeys))}
    guids = {}
    for part in world.parts:
        prod = _add_part(f, key, body, styles, storeys[part.storey], world.storeys[part.storey][1], part)
        part.guid = prod.GlobalId
        guids[prod.GlobalId] = part.name
        contained[part.storey].append(prod)
    for i, prods in contained.items():  # direct: the API call re-creates placements in set order
        if prods:
            f.createIfcRelContainedInSpatialStructure(
                guid_for(f"{key}/contains/{i}"), None, None, None, prods, storeys[i]
            )
    named = set(guids) | {e.GlobalId for e in (project, site, building, *storeys)}
    for e in f.by_type("IfcRoot"):  # relationships and openings made by the API get random ids
        if e.GlobalId not in named:
            e.GlobalId = guid_for(f"{key}/#{e.id()}/{e.is_a()}")
    f.header.file_name.time_stamp = HEADER_TIMESTAMP
    path = Path(path)
    with atomic_path(path) as tmp:
        f.write(str(tmp))
    return guids


def _entity(f, key: str, ifc_class: str, name: str, **kw):
    """A new ``ifc_class`` named ``name`` whose GlobalId follows from ``key``, its class and name."""
    import ifcopenshell.api as api

    e = api.root.create_entity(f, ifc_class=ifc_class, name=name, **kw)
    e.GlobalId = guid_for(f"{key}/{ifc_class}/{name}")
    return e


def _add_project(f, key: str, name: str):
    """The IfcProject with SI units (m, m2, m3, rad), model contexts and georeferencing; returns
    (project, the Body context)."""
    import ifcopenshell.api as api

    project = _entity(f, key, "IfcProject", name)
    length = api.unit.add_si_unit(f, unit_type="LENGTHUNIT")
    area = api.unit.add_si_unit(f, unit_type="AREAUNIT")
    volume = api.unit.add_si_unit(f, unit_type="VOLUMEUNIT")
    angle = api.unit.add_si_unit(f, unit_type="PLANEANGLEUNIT")
    project.UnitsInContext = f.createIfcUnitAssignment(
        [length, area, volume, angle]
    )  # ordered, unlike the API
    model_ctx = api.context.add_context(f, context_type="Model")
    body = api.context.add_context(
        f, context_type="Model", context_identifier="Body", target_view="MODEL_VIEW", parent=model_ctx
    )
    api.georeference.add_georeferencing(f, ifc_class="IfcMapConversion", name=PROJECTED_CRS["Name"])
    api.georeference.edit_georeferencing(f, projected_crs=PROJECTED_CRS, coordinate_operation=MAP_CONVERSION)
    return project, body


def _add_spatial_structure(f, key: str, world: World, project):
    """Site, building and one storey per ``world.storeys`` (placed at its elevation, m); returns
    (site, building, storeys)."""
    site = _entity(f, key, "IfcSite", "Site")
    building = _entity(f, key, "IfcBuilding", "Building A")
    # Aggregations written directly: the API keeps related objects in sets (order varies between runs).
    f.createIfcRelAggregates(guid_for(f"{key}/aggregates/site"), None, None, None, project, [site])
    f.createIfcRelAggregates(guid_for(f"{key}/aggregates/building"), None, None, None, site, [building])
    site.ObjectPlacement = _placement(f, None, (0.0, 0.0, 0.0))
    building.ObjectPlacement = _placement(f, site.ObjectPlacement, (0.0, 0.0, 0.0))
    storeys = []
    for sname, elev in world.storeys:
        st = _entity(f, key, "IfcBuildingStorey", sname)
        st.Elevation = float(elev)
        st.ObjectPlacement = _placement(f, building.ObjectPlacement, (0.0, 0.0, float(elev)))
        storeys.append(st)
    f.createIfcRelAggregates(guid_for(f"{key}/aggregates/storeys"), None, None, None, building, storeys)
    return site, building, storeys


def _add_styles(f) -> dict:
    """One shaded surface style per part kind (KIND_RGB); returns {kind: style}."""
    import ifcopenshell.api as api

    styles = {}
    for kind, rgb in KIND_RGB.items():
        style = api.style.add_style(f, name=kind)
        api.style.add_surface_style(
            f,
            style=style,
            ifc_class="IfcSurfaceStyleShading",
            attributes={"SurfaceColour": {"Name": None, "Red": rgb[0], "Green": rgb[1], "Blue": rgb[2]}},
        )
        styles[kind] = style
    return styles


def _add_part(f, key: str, body, styles: dict, storey, elev: float, part):
    """The product for ``part``, placed on ``storey`` (elevation ``elev`` m), with its styled box body
    and one IfcOpeningElement voiding it per opening box; returns the product."""
    import ifcopenshell.api as api

    kw = {"predefined_type": part.predefined_type} if part.predefined_type else {}
    prod = _entity(f, key, part.ifc_class, part.name, **kw)
    origin = part.origin
    prod.ObjectPlacement = _placement(f, storey.ObjectPlacement, (origin[0], origin[1], origin[2] - elev))
    rep = _box_representation(f, body, part.boxes, origin)
    api.style.assign_representation_styles(f, shape_representation=rep, styles=[styles[part.kind]])
    api.geometry.assign_representation(f, product=prod, representation=rep)
    for k, ob in enumerate(part.openings):
        op = _entity(f, key, "IfcOpeningElement", f"{part.name} opening {k}", predefined_type="OPENING")
        op.ObjectPlacement = _placement(f, prod.ObjectPlacement, (0.0, 0.0, 0.0))
        api.geometry.assign_representation(
            f, product=op, representation=_box_representation(f, body, [ob], origin)
        )
        api.feature.add_feature(f, feature=op, element=prod)
    return prod


def _placement(f, rel_to, xyz):
    pt = f.createIfcCartesianPoint([float(v) for v in xyz])
    return f.createIfcLocalPlacement(rel_to, f.createIfcAxis2Placement3D(pt, None, None))


def _box_representation(f, context, boxes, origin):
    """IfcShapeRepresentation 'Body'/'SweptSolid' with one extruded rectangle per box (local frame)."""
    items = []
    for lo, hi in boxes:
        lo = [lo[i] - origin[i] for i in range(3)]
        hi = [hi[i] - origin[i] for i in range(3)]
        centre = f.createIfcCartesianPoint([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2])
        profile = f.createIfcRectangleProfileDef(
            "AREA", None, f.createIfcAxis2Placement2D(centre, None), hi[0] - lo[0], hi[1] - lo[1]
        )
        pos = f.createIfcAxis2Placement3D(f.createIfcCartesianPoint([0.0, 0.0, lo[2]]), None, None)
        items.append(
            f.createIfcExtrudedAreaSolid(profile, pos, f.createIfcDirection([0.0, 0.0, 1.0]), hi[2] - lo[2])
        )
    return f.createIfcShapeRepresentation(context, "Body", "SweptSolid", items)


__all__ = ["write_ifc", "guid_for", "KIND_RGB", "MAP_CONVERSION", "PROJECTED_CRS", "Part"]
