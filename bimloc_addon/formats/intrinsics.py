"""Camera intrinsics files: BIMLoc JSON (DESIGN.md), OpenCV calibration YAML, ROS camera_info YAML."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..camera import Intrinsics
from ..errors import InputError
from ..fileio import write_json

_ROS_MODELS = {"plumb_bob": "opencv", "rational_polynomial": "opencv", "equidistant": "fisheye",
               "fisheye": "fisheye", "none": "none", "": "none"}


def intrinsics_to_dict(intr: Intrinsics) -> dict:
    return {"width": intr.width, "height": intr.height, "fx": intr.fx, "fy": intr.fy, "cx": intr.cx,
            "cy": intr.cy, "distortion": {"model": intr.model, "coeffs": list(intr.coeffs)}}


def intrinsics_from_dict(d: dict, source: str = "<dict>") -> Intrinsics:
    """Build from the JSON layout of DESIGN.md; unknown keys are ignored. A ``K`` 3x3 or ``hfov_deg`` /
    ``vfov_deg`` / ``dfov_deg`` may stand in for fx, fy, cx, cy."""
    if not isinstance(d, dict):
        raise InputError(f"{source}: expected a JSON object with width, height, fx, fy, cx, cy")
    try:
        width, height = int(d["width"]), int(d["height"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{source}: 'width' and 'height' must be integers ({exc})") from None
    dist = d.get("distortion") or {}
    if not isinstance(dist, dict):
        raise InputError(f"{source}: 'distortion' must be an object with 'model' and 'coeffs'")
    model = dist.get("model", "none") or "none"
    coeffs = [float(c) for c in dist.get("coeffs", [])]
    if model == "opencv" and not any(coeffs):
        model, coeffs = "none", []
    try:
        if all(k in d for k in ("fx", "fy", "cx", "cy")):
            return Intrinsics(width, height, float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                              model, tuple(coeffs))
        if "K" in d:
            return Intrinsics.from_K(np.asarray(d["K"], dtype=float), width, height, model, coeffs)
        if any(k in d for k in ("hfov_deg", "vfov_deg", "dfov_deg")):
            return Intrinsics.from_fov(width, height, d.get("hfov_deg"), d.get("vfov_deg"), d.get("dfov_deg"),
                                       model, coeffs)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{source}: bad intrinsics value ({exc})") from None
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    raise InputError(f"{source}: expected fx, fy, cx, cy (or K, or hfov_deg/vfov_deg/dfov_deg)")


def read_intrinsics(path) -> Intrinsics:
    """Read BIMLoc JSON, OpenCV calibration YAML or ROS camera_info YAML (chosen by content)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: intrinsics file does not exist")
    text = path.read_text(encoding="utf-8", errors="replace")
    if text.lstrip().startswith("{"):
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}:{exc.lineno}: not valid JSON ({exc.msg})") from None
        return intrinsics_from_dict(data, str(path))
    return _read_yaml(path, text)


def write_intrinsics(path, intr: Intrinsics, **extra) -> None:
    write_json(path, {**intrinsics_to_dict(intr), **extra})


def _read_yaml(path: Path, text: str) -> Intrinsics:
    import cv2

    body = text if text.lstrip().startswith("%YAML") else "%YAML:1.0\n" + text
    try:
        fs = cv2.FileStorage(body, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except cv2.error as exc:
        raise InputError(f"{path}: neither JSON nor a readable YAML calibration ({exc.err})") from None
    try:
        width = _fs_int(fs, ("image_width", "width"))
        height = _fs_int(fs, ("image_height", "height"))
        K = _fs_matrix(fs, ("camera_matrix", "K", "k"))
        D = _fs_matrix(fs, ("distortion_coefficients", "D", "d"))
        model_node = fs.getNode("distortion_model")
        if not model_node.empty():
            ros_model = model_node.string()
        else:
            ros_model = "plumb_bob" if D is not None else "none"
    finally:
        fs.release()
    if width is None or height is None or K is None:
        raise InputError(f"{path}: a calibration YAML needs image_width, image_height and camera_matrix")
    model = _ROS_MODELS.get(ros_model)
    if model is None:
        raise InputError(f"{path}: distortion_model {ros_model!r} is not supported "
                         f"(expected one of {sorted(_ROS_MODELS)})")
    coeffs = [] if D is None else [float(c) for c in D.ravel()]
    if model == "opencv" and len(coeffs) == 5 and not any(coeffs):
        model, coeffs = "none", []
    if model == "none":
        coeffs = []
    try:
        return Intrinsics.from_K(K.reshape(3, 3), width, height, model, coeffs)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def _fs_int(fs, names):
    for n in names:
        node = fs.getNode(n)
        if not node.empty():
            v = node.real()
            if math.isfinite(v):
                return int(v)
    return None


def _fs_matrix(fs, names):
    for n in names:
        node = fs.getNode(n)
        if node.empty():
            continue
        if node.isMap():
            data = node.getNode("data")
            if data.empty():
                continue
            if data.isSeq():  # ROS layout (plain YAML); OpenCV's !!opencv-matrix also stores 'data'
                return np.array([data.at(i).real() for i in range(data.size())])
            m = node.mat()
            return None if m is None else np.asarray(m, dtype=np.float64)
        elif node.isSeq():
            return np.array([node.at(i).real() for i in range(node.size())])
    return None
