"""Operators that create Blender cameras from engine intrinsics and poses."""

import bpy
import numpy as np
from bpy.props import FloatVectorProperty, StringProperty

from ..bimloc_addon.errors import BimlocError
from ..bimloc_addon.formats.intrinsics import read_intrinsics
from ..bimloc_addon.transforms import make_pose, quat_to_matrix
from . import convert


class BIMLOC_OT_add_camera(bpy.types.Operator):
    """Add a camera with the intrinsics of a calibration file at a pose in the BIM frame"""

    bl_idname = "bimloc.add_camera"
    bl_label = "Add Calibrated Camera"
    bl_options = {"REGISTER", "UNDO"}

    intrinsics_path: StringProperty(name="Intrinsics", subtype="FILE_PATH")
    location: FloatVectorProperty(name="Position (BIM, m)", size=3, default=(0.0, 0.0, 1.5))
    quaternion_xyzw: FloatVectorProperty(name="Rotation (x, y, z, w, OpenCV camera)", size=4,
                                         default=(-0.5, 0.5, -0.5, 0.5))
    name: StringProperty(name="Name", default="Camera")

    def execute(self, context):
        path = self.intrinsics_path or context.scene.bimloc.intrinsics_path
        try:
            intr = read_intrinsics(bpy.path.abspath(path))
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        T = make_pose(quat_to_matrix(np.array(self.quaternion_xyzw)), self.location)
        obj = convert.new_camera_object(self.name, intr, T, context.scene, context.scene.collection)
        context.scene.camera = obj
        self.report({"INFO"}, f"camera {obj.name}: {intr.width}x{intr.height}, fx={intr.fx:.1f} px")
        return {"FINISHED"}


classes = (BIMLOC_OT_add_camera,)
