"""File › Import › Trajectory (BIMLoc): a collection per trajectory with a path curve, one camera per
keyframe (every N seconds) and one animated camera, all parented to a root empty that carries the
trajectory's ``bimloc_transform`` (the similarity onto the BIM) — aligning moves everything at once.

A body trajectory (RTAB-Map's base frame) becomes camera poses with an extrinsics JSON
(``camera_to_body``); the poses are OpenCV camera-to-world, flipped to Blender cameras in convert.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..bimloc_addon.camera import Intrinsics
from ..bimloc_addon.errors import BimlocError, InputError
from ..bimloc_addon.formats.extrinsics import read_extrinsics
from ..bimloc_addon.formats.intrinsics import read_intrinsics
from ..bimloc_addon.formats.keyframes import (
    associate_keyframes,
    folder_keyframes,
    sample_every,
    video_keyframes,
)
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
    root["bimloc_times_path"] = bpy.path.abspath(times_path) if times_path else ""
    root["bimloc_extrinsics_path"] = bpy.path.abspath(extrinsics_path) if extrinsics_path else ""
    root["bimloc_sensor"] = sensor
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


def root_trajectory(root, sensor: str = "camera"):
    """The trajectory a root empty was imported from, with its extrinsics (unaligned, file frame)."""
    fmt = root.get("bimloc_trajectory_format", "AUTO")
    traj = read_trajectory(root["bimloc_trajectory_path"], None if fmt == "AUTO" else fmt,
                           times=root.get("bimloc_times_path") or None)
    if root.get("bimloc_extrinsics_path"):
        ext = read_extrinsics(root["bimloc_extrinsics_path"])
        traj = ext.lidar_trajectory(traj) if sensor == "lidar" else ext.camera_trajectory(traj)
    return traj


def import_keyframes(scene, root, source, every_s: float = 1.0, clock_offset_s: float = 0.0,
                     tolerance_s: float = 0.02, max_gap_s: float = 0.5, intr: Intrinsics | None = None):
    """Cameras (with their photo as background) for keyframes of a video or image folder, at poses of the
    trajectory under ``root``; returns the association report (largest time gap included)."""
    source = Path(bpy.path.abspath(str(source)))
    if source.is_dir():
        kfs = folder_keyframes(source, every_s)
    else:
        kfs = video_keyframes(source, source.parent / f"{source.stem}_keyframes", every_s)
    traj = root_trajectory(root, "camera")
    report = associate_keyframes(kfs, traj, clock_offset_s, tolerance_s, max_gap_s)
    intr = intr or default_intrinsics(scene)
    coll = root.users_collection[0]
    built = []
    for kf in kfs:
        if kf.pose is None:
            continue
        cam = convert.new_camera_object(f"{root.name[:-5]} photo {kf.frame_index:05d}", intr, kf.pose, scene)
        cam["bimloc_timestamp"] = kf.timestamp
        cam["bimloc_image"] = kf.image
        cam["bimloc_association"] = kf.how
        cam["bimloc_time_gap_s"] = kf.gap_s
        if Path(kf.image).is_file():
            convert.add_camera_background(cam.data, convert.load_image(kf.image))
        built.append(cam)
    for cam in built:
        coll.objects.link(cam)
        cam.parent = root  # built in the file frame: the root's transform puts it on the BIM
    report["cameras"] = len(built)
    root["bimloc_keyframe_report"] = json.dumps(report)
    return report


class BIMLOC_OT_import_keyframes(bpy.types.Operator):
    """Cameras for keyframes of a video or image folder (every N s), posed from the active trajectory"""

    bl_idname = "bimloc.import_keyframes"
    bl_label = "Keyframes from Video / Images"
    bl_options = {"REGISTER", "UNDO"}

    source: StringProperty(name="Video or folder", subtype="FILE_PATH",
                           description="a video file, or a folder with rgb.txt or timestamp-named images")
    every_s: FloatProperty(name="Every (s)", default=1.0, min=0.0)
    clock_offset_s: FloatProperty(name="Clock offset (s)", default=0.0,
                                  description="added to image times to get trajectory times")
    tolerance_s: FloatProperty(name="Nearest within (s)", default=0.02, min=0.0)
    max_gap_s: FloatProperty(name="Interpolate across (s)", default=0.5, min=0.0)

    def execute(self, context):
        root = context.active_object
        try:
            if root is None or not root.get("bimloc_trajectory_path"):
                raise InputError("make a trajectory root (imported with BIMLoc) the active object")
            rep = import_keyframes(context.scene, root, self.source, self.every_s, self.clock_offset_s,
                                   self.tolerance_s, self.max_gap_s)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{rep['cameras']} keyframe cameras ({rep['nearest']} nearest, "
                              f"{rep['interpolated']} interpolated, {rep['unmatched']} without pose); "
                              f"largest time gap {rep['largest_gap_s']:.3f} s")
        return {"FINISHED"}


def menu_import(self, context):
    self.layout.operator(BIMLOC_OT_import_trajectory.bl_idname, text="Trajectory (BIMLoc)")


classes = (BIMLOC_OT_import_trajectory, BIMLOC_OT_import_keyframes)
menus = [("TOPBAR_MT_file_import", menu_import)]
