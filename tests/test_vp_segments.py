"""LSD segments: endpoints in both cameras, great-circle normals, undistortion modes, input checks."""

import numpy as np
import pytest

from bench.bench_vp_detect import room_image
from bimloc_addon.camera import Intrinsics
from bimloc_addon.errors import InputError
from bimloc_addon.transforms import pose_from_yaw_pitch_roll
from bimloc_addon.vp.segments import detect_segments, max_line_bend_px, segments_from_endpoints, to_gray

PINHOLE = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
BARREL = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5, "opencv", (-0.28, 0.07, 0.0, 0.0, 0.0))
MILD = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5, "opencv", (-0.05, 0.01, 0.0, 0.0, 0.0))


POSE = pose_from_yaw_pitch_roll([2.0, 0.3, 1.5], np.radians(20.0), np.radians(-6.0), np.radians(3.0))


def _support_fraction(segs, R_wc, tol_deg=2.0):
    """Length fraction of segments whose plane holds one of the world axes (seen from R_wc)."""
    r = np.abs(segs.normals @ R_wc.T).min(axis=1)
    return float(segs.lengths[r < np.sin(np.radians(tol_deg))].sum() / segs.lengths.sum())


def test_pinhole_segments_and_normals():
    segs = detect_segments(room_image(PINHOLE, POSE), PINHOLE)
    assert len(segs) > 100
    assert segs.undistorted == "none"
    np.testing.assert_array_equal(segs.px, segs.px_pinhole)
    assert np.all(segs.lengths >= 20.0)
    np.testing.assert_allclose(np.linalg.norm(segs.normals, axis=1), 1.0, atol=1e-12)
    # each normal is orthogonal to the rays through both endpoints
    for end in (segs.px_pinhole[:, :2], segs.px_pinhole[:, 2:]):
        rays = np.column_stack([(end - [PINHOLE.cx, PINHOLE.cy]) / PINHOLE.fx, np.ones(len(end))])
        np.testing.assert_allclose(np.einsum("ij,ij->i", rays, segs.normals), 0.0, atol=1e-9)
    # the tile edges run along the three world axes: nearly all segment length supports one of them
    assert _support_fraction(segs, POSE[:3, :3]) > 0.93


@pytest.mark.parametrize("mode", ["points", "image"])
def test_distorted_segments_are_straight_in_the_pinhole_camera(mode):
    segs = detect_segments(room_image(BARREL, POSE), BARREL, undistort=mode)
    assert segs.undistorted == mode
    assert segs.intr == BARREL.pinhole()
    back = BARREL.undistort_px(segs.px.reshape(-1, 2)).reshape(-1, 4)
    np.testing.assert_allclose(back, segs.px_pinhole, atol=1e-6 if mode == "points" else 1e-3)
    # without undistortion most lines would miss the axes by more than 2 deg; undistorted they hold them
    assert _support_fraction(segs, POSE[:3, :3]) > 0.93
    raw = segments_from_endpoints(segs.px, PINHOLE)
    assert _support_fraction(raw, POSE[:3, :3]) < _support_fraction(segs, POSE[:3, :3]) - 0.2


def test_auto_mode_follows_line_bend():
    assert max_line_bend_px(PINHOLE) == 0.0
    assert 2.0 < max_line_bend_px(MILD) < 8.0 < max_line_bend_px(BARREL)
    img = room_image(MILD, POSE)
    assert detect_segments(img, MILD).undistorted == "points"
    assert detect_segments(room_image(BARREL, POSE), BARREL).undistorted == "image"


def test_min_length_and_empty_image():
    img = room_image(PINHOLE, POSE)
    long = detect_segments(img, PINHOLE, min_length_px=60.0)
    assert len(long) > 0 and np.all(long.lengths >= 60.0)
    blank = detect_segments(np.full((480, 640), 128, np.uint8), PINHOLE)
    assert len(blank) == 0 and blank.normals.shape == (0, 3)


def test_inputs_are_checked():
    with pytest.raises(InputError, match="640x480"):
        detect_segments(np.zeros((100, 100), np.uint8), PINHOLE)
    with pytest.raises(InputError, match="undistort"):
        detect_segments(np.zeros((480, 640), np.uint8), PINHOLE, undistort="magic")
    with pytest.raises(InputError, match="refine"):
        detect_segments(np.zeros((480, 640), np.uint8), PINHOLE, refine="best")
    colour = np.dstack([np.full((4, 4), 10, np.uint8)] * 3)
    assert to_gray(colour).shape == (4, 4)
    assert to_gray(np.full((2, 2), 65535, np.uint16)).max() == 255
    assert to_gray(np.ones((2, 2))).max() == 255
