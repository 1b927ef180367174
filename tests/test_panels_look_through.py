"""Look Through: keyframe cameras (made through operators/convert.py) with photos, errors and flags."""

import numpy as np
import pytest

from bimloc_addon.camera import Intrinsics
from bimloc_addon.transforms import look_at

pytestmark = pytest.mark.blender

INTR = Intrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)
ERRORS_M = [0.01, 0.12, 0.02, 0.45, 0.03]


@pytest.fixture
def keyframes(bpy_scene, addon, tmp_path):
    """Five cameras in a 'Refined' collection, each with a photo file and a position error."""
    import cv2

    convert = addon.operators.convert
    coll = convert.ensure_collection("Refined")
    cams = []
    for i, err in enumerate(ERRORS_M):
        photo = tmp_path / f"frame_{i:03d}.png"
        cv2.imwrite(str(photo), np.full((INTR.height, INTR.width, 3), 40 * i, np.uint8))
        T = look_at([float(i), 0.0, 1.5], [float(i), 5.0, 1.5])
        cam = convert.new_camera_object(f"KF{4 - i}", INTR, T, bpy_scene, coll)  # names not in frame order
        cam["bimloc_frame"] = 10 * i
        cam["bimloc_image"] = str(photo)
        cam["bimloc_error_m"] = err
        cams.append(cam)
    cams[2]["bimloc_flagged"] = True
    cams[2]["bimloc_flag_reason"] = "too few vanishing lines"
    return cams


def test_look_through_next_previous_and_photo(keyframes, bpy_scene):
    import bpy

    bpy_scene.bimloc.background_alpha = 0.35
    assert bpy.ops.bimloc.look_through(offset=1) == {"FINISHED"}
    assert bpy_scene.camera == keyframes[0]  # ordered by bimloc_frame, not by name
    bg = keyframes[0].data.background_images[0]
    assert keyframes[0].data.show_background_images and bg.display_depth == "FRONT"
    assert bg.alpha == pytest.approx(0.35) and bg.image.filepath.endswith("frame_000.png")
    bpy.ops.bimloc.look_through(offset=1)
    assert bpy_scene.camera == keyframes[1]
    bpy.ops.bimloc.look_through(offset=-1)
    bpy.ops.bimloc.look_through(offset=-1)
    assert bpy_scene.camera == keyframes[-1]  # wraps around
    # Looking again reuses the photo slot and updates the opacity.
    bpy_scene.bimloc.background_alpha = 0.9
    bpy.ops.bimloc.look_through(offset=0)
    assert len(keyframes[-1].data.background_images) == 1
    assert keyframes[-1].data.background_images[0].alpha == pytest.approx(0.9)
    assert bpy.ops.bimloc.look_through(camera="KF2") == {"FINISHED"} and bpy_scene.camera.name == "KF2"


def test_jump_to_flagged_frames(keyframes, bpy_scene):
    import bpy

    bpy.ops.bimloc.look_through(offset=1)  # first keyframe
    # Flagged: #2 by the refine step, #1 (0.12 m) is below the 0.30 m default, #3 (0.45 m) above it.
    bpy.ops.bimloc.look_through(offset=1, flagged_only=True)
    assert bpy_scene.camera == keyframes[2]
    bpy.ops.bimloc.look_through(offset=1, flagged_only=True)
    assert bpy_scene.camera == keyframes[3]
    bpy.ops.bimloc.look_through(offset=1, flagged_only=True)
    assert bpy_scene.camera == keyframes[2]  # wraps


def test_colour_cameras_by_error(keyframes, addon):
    import bpy

    assert bpy.ops.bimloc.color_cameras_by_error() == {"FINISHED"}
    colours = np.array([list(c.color) for c in keyframes])
    assert np.allclose(colours[0], [0, 1, 0, 1])  # 0.01 m <= 0.05 m: green
    assert np.allclose(colours[3], [1, 0, 0, 1])  # 0.45 m >= 0.30 m: red
    # 0.12 m lies 28 % of the way from 0.05 m to 0.30 m: more green than red.
    assert colours[1][1] == pytest.approx(1.0) and colours[1][0] == pytest.approx(0.56)
    assert np.allclose(colours[2], [1, 0, 0, 1])  # 0.02 m but flagged by refine: red
    lt = addon.operators.look_through
    assert lt.error_color(0.175, 0.05, 0.30) == pytest.approx((1.0, 1.0, 0.0, 1.0))


def test_no_keyframes_is_a_warning_not_a_crash(bpy_scene):
    import bpy

    assert bpy.ops.bimloc.look_through(offset=1) == {"CANCELLED"}
    assert bpy.ops.bimloc.color_cameras_by_error() == {"CANCELLED"}


def test_opacity_and_vp_switch_apply_at_once(keyframes, bpy_scene, tmp_path):
    import bpy
    import cv2

    overlay = tmp_path / "vps.png"
    cv2.imwrite(str(overlay), np.zeros((INTR.height, INTR.width, 4), np.uint8))
    keyframes[0]["bimloc_vp_overlay"] = str(overlay)
    bpy_scene.bimloc.show_vp_overlay = True
    bpy.ops.bimloc.look_through(offset=1)
    slots = {bg.image["bimloc_slot"]: bg for bg in keyframes[0].data.background_images}
    assert set(slots) == {"bimloc_photo", "bimloc_vp"} and slots["bimloc_vp"].show_background_image
    bpy_scene.bimloc.background_alpha = 0.2
    bpy_scene.bimloc.show_vp_overlay = False
    assert slots["bimloc_photo"].alpha == pytest.approx(0.2) and not slots["bimloc_vp"].show_background_image
