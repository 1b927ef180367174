"""CAMERA.json: a fixed camera's intrinsics (the intrinsics JSON of DESIGN.md) plus its pose.

The pose is ``"T_wc"`` (4x4 camera-to-world, row-major nested lists, OpenCV axes, BIM frame metres) or
``"position"`` [x, y, z] with ``"yaw_deg"``, ``"pitch_deg"``, ``"roll_deg"`` (DESIGN.md angles,
:func:`bimloc_addon.transforms.pose_from_yaw_pitch_roll`). Both may be absent: the pose then comes from
surveyed floor points (:func:`bimloc_addon.mapping.extrinsics.pose_from_floor_points`). Unknown keys are
ignored.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Intrinsics
from ..errors import InputError
from ..fileio import read_json, write_json
from ..transforms import pose_from_yaw_pitch_roll, yaw_pitch_roll_from_rotation
from .intrinsics import intrinsics_from_dict, intrinsics_to_dict
from .values import number


@dataclass
class FixedCamera:
    intrinsics: Intrinsics
    T_wc: np.ndarray | None  # None: to be solved from surveyed floor points
    name: str = "camera"


def camera_from_dict(d: dict, source: str = "<dict>") -> FixedCamera:
    intr = intrinsics_from_dict(d, source)
    T = None
    if "T_wc" in d:
        try:
            T = np.asarray(d["T_wc"], dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{source}: 'T_wc' must be a 4x4 list of numbers") from None
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise InputError(f"{source}: 'T_wc' must be a 4x4 matrix of finite numbers, got shape {T.shape}")
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
            raise InputError(f"{source}: the rotation part of 'T_wc' is not a rotation (orthonormal, det +1)")
    elif "position" in d:
        try:
            pos = np.asarray(d["position"], dtype=np.float64).reshape(3)
            angles = [math.radians(number(d.get(k, 0.0), source, k))
                      for k in ("yaw_deg", "pitch_deg", "roll_deg")]
        except (TypeError, ValueError, OverflowError):
            raise InputError(
                f"{source}: 'position' must be [x, y, z] and the angles numbers (degrees)"
            ) from None
        if not np.isfinite(pos).all():
            raise InputError(f"{source}: 'position' must hold finite numbers, got {pos.tolist()}")
        T = pose_from_yaw_pitch_roll(pos, *angles)
    return FixedCamera(intr, T, str(d.get("name", "camera")))


def read_camera_file(path) -> FixedCamera:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: camera file does not exist")
    return camera_from_dict(read_json(path, "camera file"), str(path))


def camera_to_dict(cam: FixedCamera) -> dict:
    out = {**intrinsics_to_dict(cam.intrinsics), "name": cam.name}
    if cam.T_wc is not None:
        yaw, pitch, roll = yaw_pitch_roll_from_rotation(cam.T_wc[:3, :3])
        out.update(
            T_wc=np.asarray(cam.T_wc).tolist(),
            position=cam.T_wc[:3, 3].tolist(),
            yaw_deg=math.degrees(yaw),
            pitch_deg=math.degrees(pitch),
            roll_deg=math.degrees(roll),
        )
    return out


def write_camera_file(path, cam: FixedCamera) -> None:
    write_json(path, camera_to_dict(cam))
