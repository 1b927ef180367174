"""Sensor extrinsics: ``{"camera_to_body": 4x4, "lidar_to_body": 4x4}`` (row-major, metres).

``camera_to_body`` maps camera coordinates (OpenCV axes) into the body frame (RTAB-Map's base frame:
x forward, y left, z up), so a body pose ``T_wb`` gives the camera pose ``T_wc = T_wb @ camera_to_body``.
Either key may be missing (identity); unknown keys are ignored.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import read_json, write_json
from .trajectory import Trajectory

KEYS = ("camera_to_body", "lidar_to_body")


@dataclass
class Extrinsics:
    camera_to_body: np.ndarray = field(default_factory=lambda: np.eye(4))
    lidar_to_body: np.ndarray = field(default_factory=lambda: np.eye(4))

    def camera_trajectory(self, body: Trajectory) -> Trajectory:
        return body.transformed(sensor=self.camera_to_body)

    def lidar_trajectory(self, body: Trajectory) -> Trajectory:
        return body.transformed(sensor=self.lidar_to_body)


def _matrix(path, key, value) -> np.ndarray:
    try:
        M = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{path}: '{key}' must be a 4x4 list of numbers") from None
    if M.shape != (4, 4) or not np.isfinite(M).all():
        raise InputError(f"{path}: '{key}' must be 4x4 finite numbers, got shape {M.shape}")
    if not np.allclose(M[3], [0, 0, 0, 1]) or abs(np.linalg.det(M[:3, :3]) - 1.0) > 1e-3 or \
            not np.allclose(M[:3, :3].T @ M[:3, :3], np.eye(3), atol=1e-3):
        raise InputError(f"{path}: '{key}' is not a rigid transform "
                         "(rotation and translation, last row 0 0 0 1)")
    return M


def read_extrinsics(path) -> Extrinsics:
    path = Path(path)
    data = read_json(path, "extrinsics file")
    if not isinstance(data, dict) or not any(k in data for k in KEYS):
        raise InputError(f"{path}: expected an object with 'camera_to_body' and/or 'lidar_to_body' "
                         "(4x4 each)")
    return Extrinsics(**{k: _matrix(path, k, data[k]) for k in KEYS if k in data})


def write_extrinsics(path, ext: Extrinsics) -> None:
    write_json(path, {k: getattr(ext, k).tolist() for k in KEYS})
