"""A small IFC4 model with known geometry, for tests and examples (written with ifcopenshell).

Two storeys (elevations 0 and 3 m), each a 6 m × 4 m room: four 0.2 m walls 3 m high standing on a
0.2 m slab, three columns that share ONE representation (an IfcColumnType's mapped body), an IfcSpace
(skipped by default), one IfcAnnotation with no body and one proxy whose body cannot be triangulated
(a zero-depth extrusion). Lengths are written in millimetres so that unit conversion is exercised; the
site is placed at ``site_origin_m`` (far from the origin by default, as georeferenced models are).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

SITE_ORIGIN_M = (512_345.0, 5_432_100.0, 210.0)
STOREY_ELEVATIONS_M = (0.0, 3.0)
ROOM_M = (6.0, 4.0)
WALL_T_M, WALL_H_M, SLAB_T_M = 0.2, 3.0, 0.2
COLUMN_XY_M = ((1.0, 1.0), (3.0, 1.0), (5.0, 1.0))
COLUMN_SIZE_M = (0.3, 0.3, 2.5)


def _boxes():
    """(ifc class, name, (min xyz, max xyz) in storey coordinates, metres) per box element."""
    W, D = ROOM_M
    t = WALL_T_M
    return [
        ("IfcWall", "South", ((0.0, 0.0, 0.0), (W, t, WALL_H_M))),
        ("IfcWall", "North", ((0.0, D - t, 0.0), (W, D, WALL_H_M))),
        ("IfcWall", "West", ((0.0, t, 0.0), (t, D - t, WALL_H_M))),
        ("IfcWall", "East", ((W - t, t, 0.0), (W, D - t, WALL_H_M))),
        ("IfcSlab", "Floor", ((0.0, 0.0, -SLAB_T_M), (W, D, 0.0))),
    ]


def write_sample_ifc(path, site_origin_m=SITE_ORIGIN_M) -> dict:
    """Write the model to ``path``; returns the truth: {GlobalId: {"ifc_class", "name", "storey",
    "bounds_m": (min xyz, max xyz) in the world frame, metres}} for every product with a body, plus
    "_shared" (GlobalIds of the columns), "_failing" and "_without_body"."""
    import ifcopenshell
    import ifcopenshell.api
    import ifcopenshell.guid

    mm = 1000.0
    f = ifcopenshell.api.run("project.create_file", version="IFC4")
    project = ifcopenshell.api.run("root.create_entity", f, ifc_class="IfcProject", name="Sample")
    length = ifcopenshell.api.run("unit.add_si_unit", f, unit_type="LENGTHUNIT", prefix="MILLI")
    ifcopenshell.api.run("unit.assign_unit", f, units=[length])
    model_ctx = ifcopenshell.api.run("context.add_context", f, context_type="Model")
    body = ifcopenshell.api.run(
        "context.add_context",
        f,
        context_type="Model",
        context_identifier="Body",
        target_view="MODEL_VIEW",
        parent=model_ctx,
    )
    plan = ifcopenshell.api.run("context.add_context", f, context_type="Plan")
    annotation_ctx = ifcopenshell.api.run(
        "context.add_context",
        f,
        context_type="Plan",
        context_identifier="Annotation",
        target_view="PLAN_VIEW",
        parent=plan,
    )

    def point(xyz):
        return f.createIfcCartesianPoint([float(v) for v in xyz])

    def placement(xyz, rel_to=None):
        axis = f.createIfcAxis2Placement3D(point(np.asarray(xyz) * mm), None, None)
        return f.createIfcLocalPlacement(rel_to, axis)

    def style(name, rgb):
        shading = f.createIfcSurfaceStyleShading(f.createIfcColourRgb(None, *rgb), 0.0)
        return f.createIfcSurfaceStyle(name, "BOTH", [shading])

    def box_rep(lo, hi, surface_style, depth_scale=1.0):
        lo, hi = np.asarray(lo), np.asarray(hi)
        size, centre = hi - lo, (lo + hi) / 2.0
        profile = f.createIfcRectangleProfileDef(
            "AREA",
            None,
            f.createIfcAxis2Placement2D(f.createIfcCartesianPoint([centre[0] * mm, centre[1] * mm]), None),
            size[0] * mm,
            size[1] * mm,
        )
        solid = f.createIfcExtrudedAreaSolid(
            profile,
            f.createIfcAxis2Placement3D(point((0, 0, lo[2] * mm)), None, None),
            f.createIfcDirection([0.0, 0.0, 1.0]),
            size[2] * mm * depth_scale,
        )
        f.createIfcStyledItem(solid, [surface_style], None)
        return f.createIfcShapeRepresentation(body, "Body", "SweptSolid", [solid])

    def product(ifc_class, name, rep, where, storey_entity):
        p = ifcopenshell.api.run("root.create_entity", f, ifc_class=ifc_class, name=name)
        p.ObjectPlacement = placement(where, storey_entity.ObjectPlacement)
        if rep is not None:
            p.Representation = f.createIfcProductDefinitionShape(None, None, [rep])
        if ifc_class == "IfcSpace":
            ifcopenshell.api.run("aggregate.assign_object", f, products=[p], relating_object=storey_entity)
        else:
            ifcopenshell.api.run(
                "spatial.assign_container", f, products=[p], relating_structure=storey_entity
            )
        return p

    site = ifcopenshell.api.run("root.create_entity", f, ifc_class="IfcSite", name="Site")
    building = ifcopenshell.api.run("root.create_entity", f, ifc_class="IfcBuilding", name="Building")
    site.ObjectPlacement = placement(site_origin_m)
    building.ObjectPlacement = placement((0, 0, 0), site.ObjectPlacement)
    ifcopenshell.api.run("aggregate.assign_object", f, products=[site], relating_object=project)
    ifcopenshell.api.run("aggregate.assign_object", f, products=[building], relating_object=site)
    plaster, concrete, steel = (
        style("Plaster", (0.9, 0.88, 0.85)),
        style("Concrete", (0.5, 0.5, 0.5)),
        style("Steel", (0.3, 0.35, 0.4)),
    )
    column_type = ifcopenshell.api.run("root.create_entity", f, ifc_class="IfcColumnType", name="C300")
    cx, cy, cz = COLUMN_SIZE_M
    type_rep = box_rep((-cx / 2, -cy / 2, 0.0), (cx / 2, cy / 2, cz), steel)
    rep_map = f.createIfcRepresentationMap(
        f.createIfcAxis2Placement3D(point((0, 0, 0)), None, None), type_rep
    )
    column_type.RepresentationMaps = [rep_map]
    origin = np.asarray(site_origin_m, dtype=np.float64)
    truth: dict = {"_shared": [], "_failing": [], "_without_body": []}
    for level, elevation in enumerate(STOREY_ELEVATIONS_M):
        storey_name = f"Level {level}"
        storey = ifcopenshell.api.run(
            "root.create_entity", f, ifc_class="IfcBuildingStorey", name=storey_name
        )
        storey.Elevation = elevation * mm
        storey.ObjectPlacement = placement((0, 0, elevation), building.ObjectPlacement)
        ifcopenshell.api.run("aggregate.assign_object", f, products=[storey], relating_object=building)
        base = origin + [0.0, 0.0, elevation]
        for ifc_class, name, (lo, hi) in _boxes():
            p = product(
                ifc_class,
                f"{name} {level}",
                box_rep(lo, hi, plaster if ifc_class == "IfcWall" else concrete),
                (0, 0, 0),
                storey,
            )
            truth[p.GlobalId] = {
                "ifc_class": ifc_class,
                "name": p.Name,
                "storey": storey_name,
                "bounds_m": (base + lo, base + hi),
            }
        for i, (x, y) in enumerate(COLUMN_XY_M):
            mapped = f.createIfcMappedItem(
                rep_map,
                f.createIfcCartesianTransformationOperator3D(None, None, point((0, 0, 0)), None, None),
            )
            rep = f.createIfcShapeRepresentation(body, "Body", "MappedRepresentation", [mapped])
            p = product("IfcColumn", f"Column {level}.{i}", rep, (x, y, 0.0), storey)
            ifcopenshell.api.run("type.assign_type", f, related_objects=[p], relating_type=column_type)
            lo = base + [x - cx / 2, y - cy / 2, 0.0]
            truth[p.GlobalId] = {
                "ifc_class": "IfcColumn",
                "name": p.Name,
                "storey": storey_name,
                "bounds_m": (lo, lo + [cx, cy, cz]),
            }
            truth["_shared"].append(p.GlobalId)
        product(
            "IfcSpace", f"Room {level}", box_rep((0.2, 0.2, 0.0), (5.8, 3.8, 2.8), plaster), (0, 0, 0), storey
        )
        note = product("IfcAnnotation", f"Note {level}", None, (1, 1, 0), storey)
        text = f.createIfcTextLiteral(
            "room", f.createIfcAxis2Placement3D(point((0, 0, 0)), None, None), "LEFT"
        )
        note.Representation = f.createIfcProductDefinitionShape(
            None, None, [f.createIfcShapeRepresentation(annotation_ctx, "Annotation", "Annotation2D", [text])]
        )
        truth["_without_body"].append(note.GlobalId)
        if level == 0:
            bad = product(
                "IfcBuildingElementProxy",
                "Zero-depth proxy",
                box_rep((2.0, 2.0, 0.0), (2.5, 2.5, 0.5), concrete, depth_scale=0.0),
                (0, 0, 0),
                storey,
            )
            truth["_failing"].append(bad.GlobalId)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    f.write(str(path))
    return truth


def write_bad_ifc_files(folder, sample_path) -> dict[str, str]:
    """Broken inputs beside each other in ``folder`` (from a sample written by write_sample_ifc):
    file name -> the cause its error message must state. ``missing.ifc`` is not written."""
    import ifcopenshell.api

    folder, text = Path(folder), Path(sample_path).read_text()
    (folder / "notes.ifc").write_text("not an ifc\n")
    (folder / "truncated.ifc").write_text(text[: len(text) // 2])
    (folder / "schema.ifc").write_text(text.replace("FILE_SCHEMA(('IFC4'))", "FILE_SCHEMA(('IFC9'))"))
    assert ".METRE." in text
    (folder / "unit.ifc").write_text(text.replace(".METRE.", ".FURLONG.", 1))  # no such SI unit name
    f = ifcopenshell.api.run("project.create_file", version="IFC4")
    ifcopenshell.api.run("root.create_entity", f, ifc_class="IfcProject", name="Empty")
    f.write(str(folder / "empty.ifc"))
    return {
        "missing.ifc": "does not exist",
        "notes.ifc": "not an IFC",
        "truncated.ifc": "truncated",
        "schema.ifc": "unknown IFC schema",
        "unit.ifc": "unknown length unit",
        "empty.ifc": "no products with a body",
    }
