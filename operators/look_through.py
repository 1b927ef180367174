"""Visual checking: look through a keyframe camera with its photo over the BIM, step through keyframes,
colour cameras by error and jump to flagged frames.

Keyframe cameras are the camera objects of the collection "Refined" (else "Rough"), ordered by their
``bimloc_frame`` custom property (else by name). Custom properties read from a camera (written by the
refine/keyframe operators): ``bimloc_image`` (photo path), ``bimloc_error_m`` / ``bimloc_error_deg``
(position / rotation error), ``bimloc_flagged`` (bool) and ``bimloc_flag_reason``, ``bimloc_vp_overlay``
(a PNG of the detected vanishing lines, transparent elsewhere).
"""

from __future__ import annotations

import os

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty

from . import convert

KEYFRAME_COLLECTIONS = ("Refined", "Rough")
PHOTO_SLOT = "bimloc_photo"
VP_SLOT = "bimloc_vp"


def keyframe_cameras() -> list:
    """Camera objects of the first non-empty keyframe collection, in frame order."""
    for name in KEYFRAME_COLLECTIONS:
        coll = bpy.data.collections.get(name)
        if coll is None:
            continue
        cams = [o for o in coll.all_objects if o.type == "CAMERA"]
        if cams:
            return sorted(cams, key=lambda o: (int(o.get("bimloc_frame", 1 << 30)), o.name))
    return []


def error_thresholds(context) -> tuple[float, float, float]:
    """(good m, flag m, flag degrees) from the add-on preferences (defaults when unavailable)."""
    from ..panels.preferences import preferences

    prefs = preferences(context)
    if prefs is None:
        return 0.05, 0.30, 5.0
    return prefs.error_good_m, prefs.error_bad_m, prefs.error_bad_deg


def is_flagged(obj, flag_m: float, flag_deg: float) -> bool:
    """Flagged by the step that made it, or with an error at or above the thresholds."""
    if bool(obj.get("bimloc_flagged", False)):
        return True
    err_m, err_deg = obj.get("bimloc_error_m"), obj.get("bimloc_error_deg")
    return (err_m is not None and err_m >= flag_m) or (err_deg is not None and err_deg >= flag_deg)


def error_color(error_m: float, good_m: float, bad_m: float) -> tuple[float, float, float, float]:
    """Green at or below ``good_m``, yellow half-way, red at or above ``bad_m`` (linear RGBA)."""
    t = 0.0 if bad_m <= good_m else min(max((error_m - good_m) / (bad_m - good_m), 0.0), 1.0)
    return (min(1.0, 2.0 * t), min(1.0, 2.0 * (1.0 - t)), 0.0, 1.0)


def _background_slot(cam_data, slot: str):
    for bg in cam_data.background_images:
        if bg.image is not None and bg.image.get("bimloc_slot") == slot:
            return bg
    return None


def _set_background(cam_data, slot: str, path: str, alpha: float, show: bool) -> bool:
    """Show the image at ``path`` in front of the BIM in this camera's view (created once per slot)."""
    bg = _background_slot(cam_data, slot)
    if bg is None:
        if not path or not os.path.isfile(bpy.path.abspath(path)):
            return False
        bg = convert.add_camera_background(cam_data, convert.load_image(bpy.path.abspath(path)), alpha, slot)
    bg.alpha = alpha
    bg.show_background_image = show
    cam_data.show_background_images = True
    return True


def _view_through(context, cam) -> None:
    """Every 3D view of the current screen looks through the scene camera (no screen in background)."""
    screen = getattr(context, "screen", None)
    for area in getattr(screen, "areas", ()):
        if area.type == "VIEW_3D":
            for space in area.spaces:
                if space.type == "VIEW_3D":
                    space.region_3d.view_perspective = "CAMERA"


def look_through_step(context, offset: int = 0, flagged_only: bool = False, name: str = "") -> str:
    """Make a keyframe the scene camera, photo over the BIM; returns its name.

    ``name`` picks a camera; else ``offset`` moves from the current scene camera (wrapping), and with
    ``flagged_only`` goes to the next flagged camera in that direction. Raises LookupError with a message.
    """
    scene = context.scene
    cams = keyframe_cameras()
    if not cams:
        raise LookupError("no keyframe cameras: expected camera objects in a collection named "
                          + " or ".join(f"'{c}'" for c in KEYFRAME_COLLECTIONS))
    if name:
        target = next((c for c in cams if c.name == name), None)
        if target is None:
            raise LookupError(f"camera {name!r} is not a keyframe camera")
    else:
        current = cams.index(scene.camera) if scene.camera in cams else (-1 if offset > 0 else 0)
        if flagged_only:
            _good, flag_m, flag_deg = error_thresholds(context)
            step = 1 if offset >= 0 else -1
            order = [cams[(current + step * k) % len(cams)] for k in range(1, len(cams) + 1)]
            target = next((c for c in order if is_flagged(c, flag_m, flag_deg)), None)
            if target is None:
                raise LookupError(f"no flagged keyframes among {len(cams)}")
        else:
            target = cams[(current + offset) % len(cams)] if current >= 0 else cams[0]
    settings = scene.bimloc
    scene.camera = target
    if target.get("bimloc_intrinsics") is not None:
        convert.apply_intrinsics(target.data, scene, convert.intrinsics_of_object(target, scene))
    _set_background(target.data, PHOTO_SLOT, target.get("bimloc_image", ""), settings.background_alpha, True)
    _set_background(target.data, VP_SLOT, target.get("bimloc_vp_overlay", ""), 1.0, settings.show_vp_overlay)
    _view_through(context, target)
    return target.name


def color_cameras_step(context) -> tuple[int, int]:
    """Colour keyframe cameras by position error, flagged ones red; returns (coloured, flagged)."""
    good_m, flag_m, flag_deg = error_thresholds(context)
    coloured = flagged = 0
    for cam in keyframe_cameras():
        err = cam.get("bimloc_error_m")
        flag = is_flagged(cam, flag_m, flag_deg)
        if flag:  # flagged by its step or by its error: red
            cam.color = error_color(flag_m, good_m, flag_m)
        elif err is not None:
            cam.color = error_color(float(err), good_m, flag_m)
        coloured += err is not None or flag
        flagged += flag
    screen = getattr(context, "screen", None)
    for area in getattr(screen, "areas", ()):
        for space in area.spaces:
            if space.type == "VIEW_3D":
                space.shading.color_type = "OBJECT"
    return coloured, flagged


class BIMLOC_OT_look_through(bpy.types.Operator):
    """Look through a keyframe camera with its photo over the BIM (previous, next or next flagged)"""

    bl_idname = "bimloc.look_through"
    bl_label = "Look Through Keyframe"
    bl_options = {"REGISTER", "UNDO"}

    offset: IntProperty(name="Offset", default=0, description="Keyframes to move from the current one")
    flagged_only: BoolProperty(name="Flagged only", default=False,
                               description="Move to the next flagged keyframe in the offset's direction")
    camera: StringProperty(name="Camera", default="", description="A keyframe camera by name")

    def execute(self, context):
        try:
            name = look_through_step(context, self.offset, self.flagged_only, self.camera)
        except LookupError as exc:
            self.report({"WARNING"}, str(exc))
            return {"CANCELLED"}
        cam = context.scene.objects.get(name) or bpy.data.objects[name]
        extra = f", flagged: {cam.get('bimloc_flag_reason', 'error above threshold')}" \
            if self.flagged_only else ""
        self.report({"INFO"}, f"looking through {name}{extra}")
        return {"FINISHED"}


class BIMLOC_OT_color_cameras_by_error(bpy.types.Operator):
    """Colour keyframe cameras green (good) to red (flagged) by their position error"""

    bl_idname = "bimloc.color_cameras_by_error"
    bl_label = "Colour Cameras by Error"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        coloured, flagged = color_cameras_step(context)
        if coloured == 0:
            self.report({"WARNING"}, "no keyframe camera carries an error (bimloc_error_m) or a flag: "
                                     "run Refine first")
            return {"CANCELLED"}
        self.report({"INFO"}, f"{coloured} cameras coloured, {flagged} flagged")
        return {"FINISHED"}


classes = (BIMLOC_OT_look_through, BIMLOC_OT_color_cameras_by_error)
