"""COLMAP text export: world-to-camera quaternions, corner-origin principal point, models, round trip."""

import numpy as np
import pytest

from bimloc_addon.camera import Intrinsics
from bimloc_addon.errors import InputError
from bimloc_addon.formats.colmap import camera_params, read_colmap_camera, read_colmap_images, write_colmap
from bimloc_addon.transforms import look_at


def test_round_trip_and_conventions(tmp_path):
    intr = Intrinsics(640, 480, 605.0, 604.0, 322.3, 237.8, "opencv", (-0.09, 0.06, 4e-4, -3e-4))
    poses = [
        look_at([1.0, 2.0, 1.5], [5.0, 2.5, 1.2]),
        look_at([691250.0, 5335680.0, 512.0], [691251.0, 5335681.0, 512.0]),
    ]
    write_colmap(tmp_path, intr, [("a.png", poses[0]), ("b c.png", poses[1])])
    line = next(ln for ln in (tmp_path / "cameras.txt").read_text().splitlines() if not ln.startswith("#"))
    assert line.split()[1] == "OPENCV" and float(line.split()[7]) == pytest.approx(238.3)  # cy + 0.5
    cam = read_colmap_camera(tmp_path)
    assert cam == intr
    images = read_colmap_images(tmp_path)
    assert [n for n, _ in images] == ["a.png", "b c.png"]
    for (_, T), T_ref in zip(images, poses, strict=True):
        assert np.allclose(T, T_ref, atol=1e-6)
    # COLMAP stores world-to-camera: the camera centre is -R^T t
    fields = [ln for ln in (tmp_path / "images.txt").read_text().splitlines() if not ln.startswith("#")][
        0
    ].split()
    qw, qx, qy, qz, tx, ty, tz = map(float, fields[1:8])
    from bimloc_addon.transforms import quat_to_matrix

    R_cw = quat_to_matrix([qx, qy, qz, qw])
    assert np.allclose(-R_cw.T @ [tx, ty, tz], poses[0][:3, 3], atol=1e-7)


def test_camera_models():
    assert camera_params(Intrinsics(4, 3, 2.0, 2.0, 1.5, 1.0))[0] == "PINHOLE"
    assert (
        camera_params(Intrinsics(4, 3, 2.0, 2.0, 1.5, 1.0, "opencv", (0.1, 0, 0, 0, 0.01)))[0]
        == "FULL_OPENCV"
    )
    assert (
        camera_params(Intrinsics(4, 3, 2.0, 2.0, 1.5, 1.0, "fisheye", (0.1, 0, 0, 0)))[0] == "OPENCV_FISHEYE"
    )
    with pytest.raises(InputError, match="COLMAP"):
        camera_params(Intrinsics(4, 3, 2.0, 2.0, 1.5, 1.0, "opencv", tuple([0.1] * 12)))
