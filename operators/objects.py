"""Objects seen by a fixed camera: the real camera in the BIM, and detected objects as keyframed tracks.

Settings live in ``scene.bimloc_objects``. Every track becomes an object of its class in the collection
"Detected Objects": a linked copy of the asset the user picked, else a cylinder proxy of the class
footprint; its location is keyframed at each frame it was seen (Blender frame = frame_start + frame).
"""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
from bpy.props import FloatProperty, IntProperty, PointerProperty, StringProperty

from ..bimloc_addon.errors import BimlocError, InputError
from ..panels.state import set_step_state
from . import convert

COLLECTION = "Detected Objects"
CAMERA_COLLECTION = "Fixed Cameras"
SURVEY_COLLECTION = "Survey Points"


class BIMLOC_PG_objects(bpy.types.PropertyGroup):
    camera_path: StringProperty(
        name="Camera",
        subtype="FILE_PATH",
        description="CAMERA.json: intrinsics plus T_wc or position + yaw/pitch/roll",
    )
    detections: StringProperty(
        name="Detections",
        subtype="FILE_PATH",
        description="COCO JSON, MOT CSV, YOLO txt folder, 'hog', or a YOLO .onnx model",
    )
    frames_path: StringProperty(
        name="Frames",
        subtype="FILE_PATH",
        description="Video file, image folder or camera device number (0, 1, …)",
    )
    ifc_path: StringProperty(
        name="Floor IFC",
        subtype="FILE_PATH",
        description="IFC whose slabs are the floor (empty: the plane z = Floor Z)",
    )
    floor_z: FloatProperty(name="Floor Z", default=0.0, unit="LENGTH")
    calibration_path: StringProperty(
        name="Surveyed points",
        subtype="FILE_PATH",
        description="POINTS.csv (u_px, v_px, x, y, z): pose by solvePnP or a correction",
    )
    classes_path: StringProperty(
        name="Classes", subtype="FILE_PATH", description="CLASSES.json: class -> {radius_m, height_m}"
    )
    output_path: StringProperty(
        name="Log CSV", subtype="FILE_PATH", description="Write OBJECTS.csv (and .json) here when set"
    )
    smoothing: FloatProperty(
        name="Smoothing",
        min=0.05,
        max=1.0,
        default=0.5,
        description="Track filter alpha: 1 = raw positions, smaller = smoother",
    )
    asset: PointerProperty(
        name="Asset",
        type=bpy.types.Object,
        description="Object to show for every track (default: a cylinder proxy per class)",
    )
    timer_interval: FloatProperty(name="Interval (s)", min=0.0, max=5.0, default=0.04)
    max_frames: IntProperty(name="Max frames", min=0, default=0, description="0 = all")


def settings_of(scene):
    return scene.bimloc_objects


def _abs(path: str) -> str | None:
    return bpy.path.abspath(path) if path else None


def survey_points(scene):
    """Surveyed points picked in the BIM: objects of the collection "Survey Points" that carry their
    clicked pixel as custom properties ``u_px``, ``v_px`` (OpenCV pixel centres); None when there are none."""
    from ..bimloc_addon.mapping.calibration import SurveyedPoints

    coll = bpy.data.collections.get(SURVEY_COLLECTION)
    objs = [o for o in (coll.all_objects if coll else ()) if "u_px" in o and "v_px" in o]
    if not objs:
        return None
    world = np.array([convert.world_location(o, scene) for o in objs])
    pixels = np.array([[float(o["u_px"]), float(o["v_px"])] for o in objs])
    return SurveyedPoints(pixels, world, [o.name for o in objs])


def calibration_of(scene):
    """The surveyed points: the POINTS.csv of the settings, else the scene's picked Survey Points."""
    s = settings_of(scene)
    return _abs(s.calibration_path) if s.calibration_path else survey_points(scene)


def build_session(scene, background: bool = False):
    """The engine's placer and a LiveSession from the scene settings (raises BimlocError)."""
    from ..bimloc_addon.mapping.frames import open_frames
    from ..bimloc_addon.mapping.session import LiveSession, build_placer, open_detections

    s = settings_of(scene)
    if not s.camera_path:
        raise InputError("set the camera file (CAMERA.json) first")
    if not s.detections:
        raise InputError("set the detections: a file, 'hog' or a YOLO .onnx model")
    setup = build_placer(
        _abs(s.camera_path),
        _abs(s.ifc_path),
        s.floor_z,
        calibration_of(scene),
        _abs(s.classes_path),
        smoothing=s.smoothing,
    )
    frames_src = s.frames_path if s.frames_path.strip().isdigit() else _abs(s.frames_path)
    frames = open_frames(frames_src) if frames_src else None
    det_spec = s.detections if s.detections == "hog" else _abs(s.detections)
    intr = setup.camera.intrinsics
    dets, detector = open_detections(det_spec, intr.width, intr.height)
    return setup, LiveSession(setup.placer, frames, dets, detector, background=background)


def cylinder_arrays(radius: float, height: float, sides: int = 16):
    """Vertices and triangles of a closed upright cylinder standing on z = 0 (metres)."""
    a = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    v = np.vstack(
        [
            np.column_stack([ring, np.zeros(sides)]),
            np.column_stack([ring, np.full(sides, height)]),
            [[0, 0, 0], [0, 0, height]],
        ]
    )
    i = np.arange(sides)
    j = (i + 1) % sides
    side = np.vstack([np.column_stack([i, j, j + sides]), np.column_stack([i, j + sides, i + sides])])
    caps = np.vstack(
        [
            np.column_stack([np.full(sides, 2 * sides), j, i]),
            np.column_stack([np.full(sides, 2 * sides + 1), i + sides, j + sides]),
        ]
    )
    return v, np.vstack([side, caps])


class TrackObjects:
    """Blender objects per track id, created on first sight (in an unlinked collection until ``link``)."""

    def __init__(self, scene, footprints, asset=None):
        self.scene, self.footprints, self.asset = scene, footprints, asset
        existing = bpy.data.collections.get(COLLECTION)
        self.collection = existing or bpy.data.collections.new(COLLECTION)
        self._meshes: dict[str, object] = {}
        self.objects: dict[int, object] = {
            o["bimloc_track_id"]: o for o in self.collection.objects if "bimloc_track_id" in o
        }

    def object_for(self, track_id: int, cls: str):
        obj = self.objects.get(track_id)
        if obj is not None:
            return obj
        if self.asset is not None:
            obj = bpy.data.objects.new(f"{cls} {track_id}", self.asset.data)
        else:
            mesh = self._meshes.get(cls)
            if mesh is None:
                fp = self.footprints[cls]
                v, f = cylinder_arrays(max(fp.radius_m, 0.05), fp.height_m)
                mesh = self._meshes[cls] = convert.mesh_from_arrays(f"bimloc {cls}", v, f)
            obj = bpy.data.objects.new(f"{cls} {track_id}", mesh)
        obj["bimloc_track_id"] = int(track_id)
        obj["bimloc_class"] = cls
        self.collection.objects.link(obj)
        self.objects[track_id] = obj
        return obj

    def apply(self, result, first_frame: int = 0, keyframe: bool = True) -> int:
        """Move (and keyframe) the objects of one frame's rows; returns how many moved. The footage's
        first frame (number ``first_frame`` in the detections) is the scene's frame_start."""
        frame = self.scene.frame_start + result.frame - first_frame
        for row in result.rows:
            obj = self.object_for(row.track_id, row.cls)
            convert.set_world_location(obj, self.scene, row.xyz)
            obj["bimloc_error_m"] = float(row.error_m)
            if keyframe:
                obj.keyframe_insert("location", frame=frame)
        return len(result.rows)

    def link(self) -> None:
        if self.collection.name not in self.scene.collection.children:
            self.scene.collection.children.link(self.collection)


def write_log(settings, log, report) -> str | None:
    if not settings.output_path:
        return None
    from ..bimloc_addon.mapping.pipeline import write_objects_csv, write_objects_json

    out = Path(bpy.path.abspath(settings.output_path))
    write_objects_csv(out, log.rows)
    write_objects_json(out.with_suffix(".json"), log, report)
    return str(out)


def _background_source(s) -> tuple[str, int, int] | None:
    """(file, frame count, first file number) of the footage to show behind the camera: a folder's
    first image (a numbered sequence when its names are numbers) or the video itself; None for a device."""
    from ..bimloc_addon.mapping.frames import folder_frames

    if not s.frames_path or s.frames_path.strip().isdigit():
        return None
    p = Path(bpy.path.abspath(s.frames_path))
    if p.is_dir():
        items = folder_frames(p)
        first = items[0][2]
        return str(first), len(items), int(first.stem) if first.stem.isdigit() else -1
    return (str(p), 0, 0) if p.is_file() else None


def add_footage_background(cam_data, scene, source: tuple[str, int, int], alpha: float):
    """The footage behind the camera, following the scene frame (frame_start shows the first frame)."""
    path, count, first_number = source
    image = convert.load_image(path)
    still = Path(path).suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
    if not still:
        image.source = "MOVIE"
    elif count > 1 and first_number >= 0:
        image.source = "SEQUENCE"
    bg = convert.add_camera_background(cam_data, image, alpha)
    if image.source in ("MOVIE", "SEQUENCE"):
        iu = bg.image_user
        iu.frame_duration = count or image.frame_duration
        iu.frame_start = scene.frame_start
        iu.frame_offset = first_number - 1 if image.source == "SEQUENCE" else 0
        iu.use_auto_refresh = True
    return bg


class BIMLOC_OT_setup_fixed_camera(bpy.types.Operator):
    """Add the real fixed camera (CAMERA.json, or solvePnP on surveyed points) with its current frame as
    the background"""

    bl_idname = "bimloc.setup_fixed_camera"
    bl_label = "Set Up Fixed Camera"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from ..bimloc_addon.mapping.session import build_placer

        scene = context.scene
        s = settings_of(scene)
        try:
            if not s.camera_path:
                raise InputError("set the camera file (CAMERA.json) first")
            setup = build_placer(_abs(s.camera_path), None, s.floor_z, calibration_of(scene))
            bg = _background_source(s)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        cam = setup.camera
        obj = convert.new_camera_object(cam.name, cam.intrinsics, cam.T_wc, scene)
        if bg is not None:
            add_footage_background(obj.data, scene, bg, scene.bimloc.background_alpha)
        obj["bimloc_fixed_camera"] = str(bpy.path.abspath(s.camera_path))
        coll = convert.ensure_collection(CAMERA_COLLECTION)
        coll.objects.link(obj)
        scene.camera = obj
        pose = setup.report["pose"]
        self.report(
            {"INFO"},
            f"fixed camera {obj.name}: pose from {pose['from']}"
            + (f", {pose['rms_px']:.2f} px RMS" if "rms_px" in pose else ""),
        )
        return {"FINISHED"}


class BIMLOC_OT_map_objects(bpy.types.Operator):
    """Place every detection of the footage on the BIM floor; each track becomes a keyframed object"""

    bl_idname = "bimloc.map_objects"
    bl_label = "Map Detected Objects"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        scene = context.scene
        s = settings_of(scene)
        wm = context.window_manager
        try:
            setup, session = build_session(scene)
            wm.progress_begin(0, 100)
            try:
                while session.step() is not None:
                    wm.progress_update(session.log.n_frames % 100)
                    if s.max_frames and session.log.n_frames >= s.max_frames:
                        break
            finally:
                wm.progress_end()
            log = session.log
            tracks = TrackObjects(scene, setup.placer.mapper.footprints, s.asset)
            for row_frame in _by_frame(log):
                tracks.apply(row_frame, session.first_frame)
            out = write_log(s, log, setup.report)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            set_step_state(scene, "objects", "failed", message=str(exc))
            return {"CANCELLED"}
        tracks.link()
        set_step_state(
            scene,
            "objects",
            "done",
            {"frames": log.n_frames, "tracks": len(log.tracks()), "skipped boxes": len(log.skipped)},
        )
        self.report(
            {"INFO"},
            f"{len(log.rows)} positions in {log.n_frames} frames, {len(log.tracks())} tracks, "
            f"{len(log.skipped)} boxes skipped" + (f"; log {out}" if out else ""),
        )
        return {"FINISHED"}


def _by_frame(log):
    """The log's rows regrouped as per-frame results (for keyframing after a batch run)."""
    from ..bimloc_addon.mapping.pipeline import FrameResult

    frames: dict[int, FrameResult] = {}
    for r in log.rows:
        frames.setdefault(r.frame, FrameResult(r.frame, r.timestamp, [], [])).rows.append(r)
    return [frames[k] for k in sorted(frames)]


classes = (BIMLOC_PG_objects, BIMLOC_OT_setup_fixed_camera, BIMLOC_OT_map_objects)


def register_props():
    bpy.types.Scene.bimloc_objects = PointerProperty(type=BIMLOC_PG_objects)


def unregister_props():
    del bpy.types.Scene.bimloc_objects
