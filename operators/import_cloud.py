"""File › Import › Point Cloud (BIMLoc): a decimated display copy; the full cloud stays in its file.

The object keeps ``bimloc_cloud_path`` (absolute path of the full cloud, never packed), the point counts,
and ``bimloc_transform`` / ``bimloc_scale`` (the similarity that puts the cloud onto the BIM, identity
until aligned). Large coordinates (georeferenced LAS) get the scene's false origin.
"""

from __future__ import annotations

import time
from pathlib import Path

import bpy
import numpy as np
from bpy.props import FloatProperty, IntProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..bimloc_addon.errors import BimlocError
from ..bimloc_addon.formats.clouds import SUFFIXES, read_cloud
from . import convert

FAR_M = 1000.0  # as the IFC import: beyond this a false origin keeps float32 precision
CLOUDS_COLLECTION = "BIMLoc Clouds"


def set_transform(obj, T: np.ndarray, scene) -> None:
    """Store the BIM-frame similarity on ``obj`` and show it (matrix_world, false origin respected)."""
    T = np.asarray(T, dtype=np.float64)
    obj["bimloc_transform"] = [float(v) for v in T.ravel()]
    obj["bimloc_scale"] = float(np.cbrt(np.linalg.det(T[:3, :3])))
    obj.matrix_world = convert.similarity_to_blender(T, scene)


def get_transform(obj) -> np.ndarray:
    stored = obj.get("bimloc_transform")
    return np.eye(4) if stored is None else np.array(stored, dtype=np.float64).reshape(4, 4)


def ensure_false_origin(scene, points: np.ndarray) -> None:
    if scene.get("bimloc_false_origin") is None:
        lo, hi = points.min(axis=0), points.max(axis=0)
        far = np.maximum(np.abs(lo), np.abs(hi)) > FAR_M
        if far.any():
            convert.set_false_origin(scene, np.where(far, np.round((lo + hi) / 2.0), 0.0))


def import_cloud(scene, path, max_display_points: int = 1_000_000, radius_m: float = 0.01, name: str = ""):
    """Read ``path``, build its display object and link it in the clouds collection; returns the object."""
    t0 = time.perf_counter()
    path = Path(bpy.path.abspath(str(path))).resolve()
    cloud = read_cloud(path)
    shown = cloud.decimated(max_display_points)
    ensure_false_origin(scene, cloud.points)
    obj = convert.new_points_object(name or path.stem, shown.points, shown.colors, scene, radius_m)
    obj["bimloc_cloud_path"] = str(path)
    obj["bimloc_points_total"] = len(cloud)
    obj["bimloc_points_shown"] = len(shown)
    obj["bimloc_points_invalid"] = cloud.n_invalid
    if cloud.scan_poses:
        obj["bimloc_scan_poses"] = [float(v) for P in cloud.scan_poses for v in P.ravel()]
    obj.matrix_world = convert.similarity_to_blender(np.eye(4), scene)
    obj["bimloc_transform"] = [float(v) for v in np.eye(4).ravel()]
    obj["bimloc_scale"] = 1.0
    convert.ensure_collection(CLOUDS_COLLECTION, scene.collection).objects.link(obj)
    obj["bimloc_import_s"] = time.perf_counter() - t0
    return obj


class BIMLOC_OT_import_cloud(bpy.types.Operator, ImportHelper):
    """Import a point cloud (PLY, PCD, XYZ, PTS, LAS/LAZ, E57) as points with colours"""

    bl_idname = "bimloc.import_cloud"
    bl_label = "Import Point Cloud (BIMLoc)"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default=";".join(f"*{s}" for s in SUFFIXES), options={"HIDDEN"})
    max_display_points: IntProperty(name="Points shown", default=1_000_000, min=1000,
                                    description="Display at most this many points (a random subset); "
                                                "the full cloud stays in its file")
    point_radius: FloatProperty(name="Point radius (m)", default=0.01, min=0.0005, max=1.0)
    name: StringProperty(name="Name", default="")

    def execute(self, context):
        try:
            obj = import_cloud(context.scene, self.filepath, self.max_display_points, self.point_radius,
                               self.name)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{obj.name}: {obj['bimloc_points_shown']:,} of {obj['bimloc_points_total']:,} "
                              f"points shown ({obj['bimloc_import_s']:.1f} s)")
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(BIMLOC_OT_import_cloud.bl_idname, text="Point Cloud (BIMLoc)")


classes = (BIMLOC_OT_import_cloud,)
menus = [("TOPBAR_MT_file_import", menu_import)]
