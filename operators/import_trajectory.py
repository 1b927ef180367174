"""File › Import › Trajectory (BIMLoc): a collection per trajectory with a path curve, one camera per
keyframe (every N seconds) and one animated camera, all parented to a root empty that carries the
trajectory's ``bimloc_transform`` (the similarity onto the BIM) — aligning moves everything at once.

A body trajectory (RTAB-Map's base frame) becomes camera poses with an extrinsics JSON
(``camera_to_body``); the poses are OpenCV camera-to-world, flipped to Blender cameras in convert.py.
"""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..bimloc_addon.camera import Intrinsics
from ..bimloc_addon.errors import BimlocError, InputError
from ..bimloc_addon.formats.extrinsics import read_extrinsics
from ..bimloc_addon.formats.intrinsics import read_intrinsics
from ..bimloc_addon.formats.keyframes import sample_every
from ..bimloc_addon.formats.trajectory import read_trajectory
from . import convert
from .import_cloud import get_transform, set_transform

MAX_ANIMATION_KEYS = 5000
FORMATS = [("AUTO", "Detect", "from the file"), ("tum", "TUM", ""), ("kitti", "KITTI", "12 numbers per line"),
           ("euroc", "EuRoC CSV", "ground truth, ns"), ("rtabmap", "RTAB-Map poses", "poses.txt"),
           ("rtabmap-db", "RTAB-Map database", "optimized poses of a .db")]


def default_intrinsics(scene) -> Intrinsics:
    path = getattr(getattr(scene, "bimloc", None), "intrinsics_path", "")
    if path:
        return read_intrinsics(bpy.path.abspath(path))
    return Intrinsics.from_fov(640, 480, hfov_deg=69.0)


def import_trajectory(scene, path, fmt: str = "AUTO", times_path: str = "", extrinsics_path: str = "",
                      sensor: str = "camera", keyframe_every_s: float = 1.0, intr: Intrinsics | None = None,
                      cloud_name: str = ""):
    """Build the trajectory's collection (linked last) and return its root empty; ``cloud_name`` links it
    to a cloud object so that aligning the cloud moves the trajectory too."""
    cloud = bpy.data.objects.get(cloud_name) if cloud_name else None
    if cloud_name and (cloud is None or cloud.get("bimloc_transform") is None):
        raise InputError(f"no BIMLoc cloud object named {cloud_name!r} to attach the trajectory to")
    path = Path(bpy.path.abspath(str(path))).resolve()
    traj = read_trajectory(path, None if fmt == "AUTO" else fmt,
                           times=bpy.path.abspath(times_path) if times_path else None)
    if extrinsics_path:
        ext = read_extrinsics(bpy.path.abspath(extrinsics_path))
        traj = ext.lidar_trajectory(traj) if sensor == "lidar" else ext.camera_trajectory(traj)
    intr = intr or default_intrinsics(scene)
    name = path.stem
    coll = bpy.data.collections.new(f"Trajectory {name}")
    root = bpy.data.objects.new(f"{name} root", None)
    root.empty_display_type = "ARROWS"
    root["bimloc_trajectory_path"] = str(path)
    root["bimloc_trajectory_format"] = fmt
    root["bimloc_poses"] = len(traj)
    coll.objects.link(root)
    members = [convert.new_path_curve(f"{name} path", traj.positions, scene)]
    keep = sample_every(traj.timestamps, keyframe_every_s)
    for k in keep:
        cam = convert.new_camera_object(f"{name} kf {k:05d}", intr, traj.poses[k], scene)
        cam["bimloc_timestamp"] = float(traj.timestamps[k])
        cam.data.display_size = 0.2
        members.append(cam)
    anim = convert.new_camera_object(f"{name} camera", intr, traj.poses[0], scene)
    stride = max(1, int(np.ceil(len(traj) / MAX_ANIMATION_KEYS)))
    fps = scene.render.fps / scene.render.fps_base
    frames = 1 + np.round((traj.timestamps[::stride] - traj.timestamps[0]) * fps)
    convert.animate_camera(anim, frames, traj.poses[::stride], scene)
    anim["bimloc_time_origin_s"] = float(traj.timestamps[0])
    members.append(anim)
    for obj in members:
        coll.objects.link(obj)
        obj.parent = root
    set_transform(root, get_transform(cloud) if cloud is not None else np.eye(4), scene)
    root["bimloc_keyframes"] = len(keep)
    if cloud is not None:
        cloud["bimloc_trajectory"] = root.name
        root["bimloc_trajectory"] = cloud.name
    scene.collection.children.link(coll)
    scene.frame_end = max(scene.frame_end, int(frames[-1]))
    return root


class BIMLOC_OT_import_trajectory(bpy.types.Operator, ImportHelper):
    """Import a trajectory (TUM, KITTI, EuRoC, RTAB-Map) as a path, keyframe cameras and an animated camera"""

    bl_idname = "bimloc.import_trajectory"
    bl_label = "Import Trajectory (BIMLoc)"
    bl_options = {"REGISTER", "UNDO"}

    filter_glob: StringProperty(default="*.txt;*.csv;*.db;*.tum;*.kitti", options={"HIDDEN"})
    format: EnumProperty(name="Format", items=FORMATS, default="AUTO")
    times_path: StringProperty(name="KITTI times", subtype="FILE_PATH",
                               description="one timestamp per line, for KITTI / raw RTAB-Map poses")
    extrinsics_path: StringProperty(name="Extrinsics", subtype="FILE_PATH",
                                    description='JSON {"camera_to_body": 4x4, "lidar_to_body": 4x4}')
    sensor: EnumProperty(name="Sensor", items=[("camera", "Camera", ""), ("lidar", "LiDAR", "")],
                         default="camera", description="which sensor's poses to show, with extrinsics")
    keyframe_every_s: FloatProperty(name="Keyframe every (s)", default=1.0, min=0.0)
    cloud: StringProperty(name="Cloud", description="the cloud object this trajectory belongs to "
                                                    "(aligning one moves both)")

    def execute(self, context):
        try:
            root = import_trajectory(context.scene, self.filepath, self.format, self.times_path,
                                     self.extrinsics_path, self.sensor, self.keyframe_every_s,
                                     cloud_name=self.cloud)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{root.name}: {root['bimloc_poses']} poses, "
                              f"{root['bimloc_keyframes']} keyframes")
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(BIMLOC_OT_import_trajectory.bl_idname, text="Trajectory (BIMLoc)")


classes = (BIMLOC_OT_import_trajectory,)
menus = [("TOPBAR_MT_file_import", menu_import)]
