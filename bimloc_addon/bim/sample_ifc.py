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


MM = 1000.0  # the file's length unit is the millimetre


class _SampleFile:
    """The sample's IFC4 file while it is written: its contexts, and the helpers every stage uses
    (placements, styles, extruded boxes, products in a storey)."""

    def __init__(self):
        import ifcopenshell.api

        self.api = ifcopenshell.api
        self.f = self.api.run("project.create_file", version="IFC4")
        self.project = self.run("root.create_entity", ifc_class="IfcProject", name="Sample")
        length = self.run("unit.add_si_unit", unit_type="LENGTHUNIT", prefix="MILLI")
        self.run("unit.assign_unit", units=[length])
        model_ctx = self.run("context.add_context", context_type="Model")
        self.body = self.run("context.add_context", context_type="Model", context_identifier="Body",
                             target_view="MODEL_VIEW", parent=model_ctx)
        plan = self.run("context.add_context", context_type="Plan")
        self.annotation = self.run("context.add_context", context_type="Plan",
                                   context_identifier="Annotation", target_view="PLAN_VIEW", parent=plan)

    def run(self, usecase: str, **kwargs):
        return self.api.run(usecase, self.f, **kwargs)

    def point(self, xyz):
        return self.f.createIfcCartesianPoint([float(v) for v in xyz])

    def placement(self, xyz, rel_to=None):
        axis = self.f.createIfcAxis2Placement3D(self.point(np.asarray(xyz) * MM), None, None)
        return self.f.createIfcLocalPlacement(rel_to, axis)

    def style(self, name, rgb):
        shading = self.f.createIfcSurfaceStyleShading(self.f.createIfcColourRgb(None, *rgb), 0.0)
        return self.f.createIfcSurfaceStyle(name, "BOTH", [shading])

    def box_rep(self, lo, hi, surface_style, depth_scale=1.0):
        f = self.f
        lo, hi = np.asarray(lo), np.asarray(hi)
        size, centre = hi - lo, (lo + hi) / 2.0
        profile = f.createIfcRectangleProfileDef(
            "AREA",
            None,
            f.createIfcAxis2Placement2D(f.createIfcCartesianPoint([centre[0] * MM, centre[1] * MM]), None),
            size[0] * MM,
            size[1] * MM,
        )
        solid = f.createIfcExtrudedAreaSolid(
            profile,
            f.createIfcAxis2Placement3D(self.point((0, 0, lo[2] * MM)), None, None),
            f.createIfcDirection([0.0, 0.0, 1.0]),
            size[2] * MM * depth_scale,
        )
        f.createIfcStyledItem(solid, [surface_style], None)
        return f.createIfcShapeRepresentation(self.body, "Body", "SweptSolid", [solid])

    def product(self, ifc_class, name, rep, where, storey_entity):
        p = self.run("root.create_entity", ifc_class=ifc_class, name=name)
        p.ObjectPlacement = self.placement(where, storey_entity.ObjectPlacement)
        if rep is not None:
            p.Representation = self.f.createIfcProductDefinitionShape(None, None, [rep])
        if ifc_class == "IfcSpace":
            self.run("aggregate.assign_object", products=[p], relating_object=storey_entity)
        else:
            self.run("spatial.assign_container", products=[p], relating_structure=storey_entity)
        return p


def write_sample_ifc(path, site_origin_m=SITE_ORIGIN_M) -> dict:
    """Write the model to ``path``; returns the truth: {GlobalId: {"ifc_class", "name", "storey",
    "bounds_m": (min xyz, max xyz) in the world frame, metres}} for every product with a body, plus
    "_shared" (GlobalIds of the columns), "_failing" and "_without_body". Stages: the file and its
    contexts, site and building, styles, the column type, then each storey's elements."""
    s = _SampleFile()
    building = _site_and_building(s, site_origin_m)
    styles = {
        "plaster": s.style("Plaster", (0.9, 0.88, 0.85)),
        "concrete": s.style("Concrete", (0.5, 0.5, 0.5)),
        "steel": s.style("Steel", (0.3, 0.35, 0.4)),
    }
    column_type, rep_map = _column_type(s, styles["steel"])
    origin = np.asarray(site_origin_m, dtype=np.float64)
    truth: dict = {"_shared": [], "_failing": [], "_without_body": []}
    for level, elevation in enumerate(STOREY_ELEVATIONS_M):
        storey = s.run("root.create_entity", ifc_class="IfcBuildingStorey", name=f"Level {level}")
        storey.Elevation = elevation * MM
        storey.ObjectPlacement = s.placement((0, 0, elevation), building.ObjectPlacement)
        s.run("aggregate.assign_object", products=[storey], relating_object=building)
        base = origin + [0.0, 0.0, elevation]
        _boxes_of_storey(s, storey, level, base, styles, truth)
        _columns_of_storey(s, storey, level, base, column_type, rep_map, truth)
        _extras_of_storey(s, storey, level, styles, truth)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    s.f.write(str(path))
    return truth


def _site_and_building(s: _SampleFile, site_origin_m):
    site = s.run("root.create_entity", ifc_class="IfcSite", name="Site")
    building = s.run("root.create_entity", ifc_class="IfcBuilding", name="Building")
    site.ObjectPlacement = s.placement(site_origin_m)
    building.ObjectPlacement = s.placement((0, 0, 0), site.ObjectPlacement)
    s.run("aggregate.assign_object", products=[site], relating_object=s.project)
    s.run("aggregate.assign_object", products=[building], relating_object=site)
    return building


def _column_type(s: _SampleFile, steel):
    """The IfcColumnType whose one mapped body every column shares; returns it and its map."""
    column_type = s.run("root.create_entity", ifc_class="IfcColumnType", name="C300")
    cx, cy, cz = COLUMN_SIZE_M
    type_rep = s.box_rep((-cx / 2, -cy / 2, 0.0), (cx / 2, cy / 2, cz), steel)
    rep_map = s.f.createIfcRepresentationMap(
        s.f.createIfcAxis2Placement3D(s.point((0, 0, 0)), None, None), type_rep
    )
    column_type.RepresentationMaps = [rep_map]
    return column_type, rep_map


def _boxes_of_storey(s: _SampleFile, storey, level: int, base, styles: dict, truth: dict) -> None:
    """The four walls and the slab (``_boxes``)."""
    for ifc_class, name, (lo, hi) in _boxes():
        style = styles["plaster"] if ifc_class == "IfcWall" else styles["concrete"]
        p = s.product(ifc_class, f"{name} {level}", s.box_rep(lo, hi, style), (0, 0, 0), storey)
        truth[p.GlobalId] = {
            "ifc_class": ifc_class,
            "name": p.Name,
            "storey": storey.Name,
            "bounds_m": (base + lo, base + hi),
        }


def _columns_of_storey(s: _SampleFile, storey, level: int, base, column_type, rep_map, truth: dict) -> None:
    """Three columns, each an IfcMappedItem of the type's one body."""
    cx, cy, cz = COLUMN_SIZE_M
    for i, (x, y) in enumerate(COLUMN_XY_M):
        mapped = s.f.createIfcMappedItem(
            rep_map,
            s.f.createIfcCartesianTransformationOperator3D(None, None, s.point((0, 0, 0)), None, None),
        )
        rep = s.f.createIfcShapeRepresentation(s.body, "Body", "MappedRepresentation", [mapped])
        p = s.product("IfcColumn", f"Column {level}.{i}", rep, (x, y, 0.0), storey)
        s.run("type.assign_type", related_objects=[p], relating_type=column_type)
        lo = base + [x - cx / 2, y - cy / 2, 0.0]
        truth[p.GlobalId] = {
            "ifc_class": "IfcColumn",
            "name": p.Name,
            "storey": storey.Name,
            "bounds_m": (lo, lo + [cx, cy, cz]),
        }
        truth["_shared"].append(p.GlobalId)


def _extras_of_storey(s: _SampleFile, storey, level: int, styles: dict, truth: dict) -> None:
    """The IfcSpace, an IfcAnnotation without a body and, on level 0, a proxy that fails to triangulate."""
    s.product("IfcSpace", f"Room {level}", s.box_rep((0.2, 0.2, 0.0), (5.8, 3.8, 2.8), styles["plaster"]),
              (0, 0, 0), storey)
    note = s.product("IfcAnnotation", f"Note {level}", None, (1, 1, 0), storey)
    text = s.f.createIfcTextLiteral(
        "room", s.f.createIfcAxis2Placement3D(s.point((0, 0, 0)), None, None), "LEFT"
    )
    note.Representation = s.f.createIfcProductDefinitionShape(
        None, None, [s.f.createIfcShapeRepresentation(s.annotation, "Annotation", "Annotation2D", [text])]
    )
    truth["_without_body"].append(note.GlobalId)
    if level == 0:
        bad = s.product(
            "IfcBuildingElementProxy",
            "Zero-depth proxy",
            s.box_rep((2.0, 2.0, 0.0), (2.5, 2.5, 0.5), styles["concrete"], depth_scale=0.0),
            (0, 0, 0),
            storey,
        )
        truth["_failing"].append(bad.GlobalId)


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
