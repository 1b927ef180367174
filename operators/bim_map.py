"""Build a localization map from an IFC (MAP.ply, MAP.elements.json, MAP.mesh.ply) and show its points."""

from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, FloatProperty, StringProperty

from ..bimloc_addon.bim.mapfile import read_map
from ..bimloc_addon.bim.sampling import DEFAULT_DENSITY_PTS_PER_M2, make_map
from ..bimloc_addon.errors import BimlocError, InputError
from ..bimloc_addon.fileio import output_transaction
from . import convert


def _imported_ifc(context) -> str:
    """The IFC file of the active object or, failing that, of any imported object."""
    obj = context.active_object
    if obj is not None and obj.get("ifc_file"):
        return obj["ifc_file"]
    return next((o["ifc_file"] for o in bpy.data.objects if o.get("ifc_file")), "")


class BIMLOC_OT_bim_map(bpy.types.Operator):
    """Sample the IFC model into a localization map (points with outward normals and element ids)"""

    bl_idname = "bimloc.bim_map"
    bl_label = "Build Localization Map"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="IFC", subtype="FILE_PATH",
                             description="IFC model (default: the imported one)")
    out: StringProperty(name="Map", subtype="FILE_PATH", description="MAP.ply (default: beside the IFC)")
    storey: StringProperty(name="Storey", description="Only this storey (name or GlobalId); empty: all")
    density: FloatProperty(name="Density (pts/m²)", default=DEFAULT_DENSITY_PTS_PER_M2, min=0.1,
                           soft_max=2000.0)
    exclude: StringProperty(name="Exclude classes", default="",
                            description="IFC classes (with subclasses) left out, comma-separated, "
                                        "e.g. IfcDoor,IfcFurnishingElement")
    keep_hidden: BoolProperty(name="Keep hidden faces", default=False)
    show: BoolProperty(name="Show points", default=True, description="Add the map's points as an object")

    def execute(self, context):
        ifc = bpy.path.abspath(self.filepath) if self.filepath else _imported_ifc(context)
        try:
            if not ifc:
                raise InputError("no IFC given and no imported IFC object in this file")
            out = Path(bpy.path.abspath(self.out)) if self.out else Path(ifc).with_suffix(".map.ply")
            exclude = [c.strip() for c in self.exclude.split(",") if c.strip()]
            with output_transaction():  # MAP.ply, .elements.json, .mesh.ply: all replaced or none
                summary = make_map(ifc, out, self.storey or None, self.density, exclude, self.keep_hidden)
            if self.show:
                self._show(context, out)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"map {out.name}: {summary['points']} points on {summary['elements']} "
                              f"elements, {len(summary['failures'])} products failed to triangulate")
        return {"FINISHED"}

    @staticmethod
    def _show(context, out: Path) -> None:
        """The points as a vertex-only mesh (false origin removed), in the collection "BIMLoc maps"."""
        bim_map = read_map(out)
        mesh = convert.mesh_from_arrays(out.stem, bim_map.points, np.empty((0, 3), dtype=np.int32),
                                        offset=convert.false_origin(context.scene))
        obj = bpy.data.objects.get(out.stem)
        if obj is not None and obj.get("bimloc_map") == str(out):
            old, obj.data = obj.data, mesh
            if old.users == 0:
                bpy.data.meshes.remove(old)
            return
        obj = bpy.data.objects.new(out.stem, mesh)
        obj["bimloc_map"] = str(out)
        convert.ensure_collection("BIMLoc maps", context.scene.collection).objects.link(obj)


classes = (BIMLOC_OT_bim_map,)
