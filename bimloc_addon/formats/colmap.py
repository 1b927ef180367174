"""COLMAP text models (cameras.txt, images.txt; points3D.txt empty) for refined cameras.

COLMAP stores world-to-camera poses (quaternion qw qx qy qz, translation) with the same camera axes as
OpenCV (x right, y down, z forward), and puts the image origin at the top-left corner of the top-left
pixel, so its principal point is ours + 0.5 px. Camera models: PINHOLE (no distortion), OPENCV
(k1 k2 p1 p2), FULL_OPENCV (k1 k2 p1 p2 k3 k4 k5 k6), OPENCV_FISHEYE (k1..k4).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera import Intrinsics
from ..errors import InputError
from ..fileio import write_text
from ..transforms import invert, make_pose, matrix_to_quat, quat_to_matrix


def camera_params(intr: Intrinsics) -> tuple[str, list[float]]:
    """COLMAP model name and parameters (principal point in COLMAP's corner convention)."""
    base = [intr.fx, intr.fy, intr.cx + 0.5, intr.cy + 0.5]
    if not intr.has_distortion:
        return "PINHOLE", base
    c = list(intr.coeffs)
    if intr.model == "fisheye":
        return "OPENCV_FISHEYE", base + c
    if len(c) == 4 or (len(c) == 5 and c[4] == 0.0):
        return "OPENCV", base + c[:4]
    if len(c) <= 8:
        return "FULL_OPENCV", base + (c + [0.0] * 8)[:8]
    raise InputError(f"COLMAP has no camera model for {len(c)} OpenCV coefficients (thin prism / tilt)")


def write_colmap(folder, intr: Intrinsics, images: list[tuple[str, np.ndarray]], camera_id: int = 1) -> None:
    """Write cameras.txt, images.txt (no 2D points) and an empty points3D.txt; ``images`` are
    (file name, camera-to-world T_wc) pairs."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    model, params = camera_params(intr)
    write_text(folder / "cameras.txt",
               "# Camera list with one line of data per camera:\n"
               "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
               f"# Number of cameras: 1\n{camera_id} {model} {intr.width} {intr.height} "
               + " ".join(f"{p:.10g}" for p in params) + "\n")
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)", f"# Number of images: {len(images)}"]
    for i, (name, T_wc) in enumerate(images, 1):
        T_cw = invert(np.asarray(T_wc, dtype=np.float64))
        x, y, z, w = matrix_to_quat(T_cw[:3, :3])
        t = T_cw[:3, 3]
        lines.append(f"{i} {w:.12f} {x:.12f} {y:.12f} {z:.12f} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} "
                     f"{camera_id} {name}")
        lines.append("")
    write_text(folder / "images.txt", "\n".join(lines) + "\n")
    write_text(folder / "points3D.txt", "# 3D point list (empty: poses only)\n")


def read_colmap_images(folder) -> list[tuple[str, np.ndarray]]:
    """(name, camera-to-world T_wc) per image of a COLMAP images.txt."""
    path = Path(folder) / "images.txt"
    if not path.is_file():
        raise InputError(f"{path}: no images.txt")
    out = []
    lines = [ln for ln in path.read_text().splitlines() if not ln.startswith("#")]
    for lineno, line in enumerate(lines[::2], 1):
        parts = line.split()
        if len(parts) < 10:
            raise InputError(f"{path}: image entry {lineno}: expected 10 fields, got {line!r}")
        qw, qx, qy, qz, tx, ty, tz = map(float, parts[1:8])
        T_cw = make_pose(quat_to_matrix([qx, qy, qz, qw]), [tx, ty, tz])
        out.append((" ".join(parts[9:]), invert(T_cw)))
    return out


def read_colmap_camera(folder) -> Intrinsics:
    """The first camera of a COLMAP cameras.txt as Intrinsics (our pixel-centre convention)."""
    path = Path(folder) / "cameras.txt"
    if not path.is_file():
        raise InputError(f"{path}: no cameras.txt")
    for line in path.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        parts = line.split()
        model, w, h = parts[1], int(parts[2]), int(parts[3])
        p = [float(v) for v in parts[4:]]
        fx, fy, cx, cy = p[0], p[1], p[2] - 0.5, p[3] - 0.5
        kind = {"PINHOLE": "none", "OPENCV": "opencv", "FULL_OPENCV": "opencv", "OPENCV_FISHEYE": "fisheye"}
        if model not in kind:
            raise InputError(f"{path}: camera model {model} is not read (expected one of {sorted(kind)})")
        return Intrinsics(w, h, fx, fy, cx, cy, kind[model], tuple(p[4:]))
    raise InputError(f"{path}: no camera line")
