"""Surveyed floor points (POINTS.csv) and the camera pose they give (cv2.solvePnP).

POINTS.csv has a header naming at least ``u_px, v_px, x, y, z`` (``u``/``v`` accepted): the point's
pixel in OpenCV pixel-centre coordinates (pixel (0, 0)'s centre is (0, 0)) and its surveyed BIM position
(metres). Other columns (a name, notes) are ignored.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Intrinsics
from ..errors import ConvergenceError, GeometryError, InputError
from ..formats.values import read_text
from ..transforms import invert, make_pose, rotvec_to_matrix

_ALIASES = {
    "u_px": ("u_px", "u", "px_u", "pixel_u"),
    "v_px": ("v_px", "v", "px_v", "pixel_v"),
    "x": ("x", "x_m"),
    "y": ("y", "y_m"),
    "z": ("z", "z_m"),
}


@dataclass
class SurveyedPoints:
    pixels: np.ndarray  # (N, 2) OpenCV pixel centres
    world: np.ndarray  # (N, 3) BIM frame, metres
    names: list[str]


def read_points(path) -> SurveyedPoints:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: surveyed points file does not exist")
    text = read_text(path, "surveyed points file")
    rows = [r for r in csv.reader(io.StringIO(text, newline="")) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise InputError(f"{path}: empty")
    header = [h.strip().lower() for h in rows[0]]
    cols = {}
    for key, names in _ALIASES.items():
        idx = next((header.index(n) for n in names if n in header), None)
        if idx is None:
            raise InputError(f"{path}:1: the header needs columns u_px, v_px, x, y, z (got {rows[0]})")
        cols[key] = idx
    name_col = header.index("name") if "name" in header else (header.index("id") if "id" in header else None)
    px, world, names = [], [], []
    for lineno, r in enumerate(rows[1:], 2):
        try:
            px.append([float(r[cols["u_px"]]), float(r[cols["v_px"]])])
            world.append([float(r[cols["x"]]), float(r[cols["y"]]), float(r[cols["z"]])])
        except (ValueError, IndexError):
            raise InputError(f"{path}:{lineno}: expected numbers for u_px, v_px, x, y, z, got {r}") from None
        if not np.isfinite(px[-1] + world[-1]).all():
            raise InputError(f"{path}:{lineno}: u_px, v_px, x, y, z must be finite numbers, got {r}")
        names.append(r[name_col] if name_col is not None and name_col < len(r) else str(lineno - 1))
    return SurveyedPoints(np.array(px).reshape(-1, 2), np.array(world).reshape(-1, 3), names)


def pose_from_floor_points(intr: Intrinsics, pixels, world) -> tuple[np.ndarray, float]:
    """Camera-to-world pose from >= 4 surveyed points (pixels in OpenCV centre coordinates, distorted as
    recorded) and the RMS reprojection error in pixels. Coplanar floor points: IPPE, then LM refinement."""
    import cv2

    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    X = np.asarray(world, dtype=np.float64).reshape(-1, 3)
    if len(X) < 4:
        raise InputError(f"solving the camera pose needs at least 4 surveyed points, got {len(X)}")
    centred = X - X.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[1] < 1e-6 * max(sv[0], 1e-12):
        raise GeometryError("the surveyed points are collinear: the camera pose is not determined")
    planar = sv[2] < 1e-6 * sv[0]
    dist = intr.dist if intr.has_distortion and intr.model == "opencv" else None
    if intr.model == "fisheye" and intr.has_distortion:  # solvePnP knows the pinhole+Brown model only
        px = intr.undistort_px(px.reshape(-1, 2)).reshape(-1, 1, 2)
    origin = X.mean(axis=0)
    flag = cv2.SOLVEPNP_IPPE if planar else cv2.SOLVEPNP_ITERATIVE
    ok, rvec, tvec = cv2.solvePnP(X - origin, px, intr.K, dist, flags=flag)
    if not ok:
        raise ConvergenceError("solvePnP found no camera pose for the surveyed points")
    rvec, tvec = cv2.solvePnPRefineLM(X - origin, px, intr.K, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(X - origin, rvec, tvec, intr.K, dist)
    rms = float(np.sqrt(((proj - px) ** 2).sum(axis=2).mean()))
    T_cw = make_pose(rotvec_to_matrix(rvec.ravel()), tvec.ravel())
    T_wc = invert(T_cw)
    T_wc[:3, 3] += origin
    return T_wc, rms
