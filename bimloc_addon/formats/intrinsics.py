"""Camera intrinsics files: BIMLoc JSON (DESIGN.md), OpenCV calibration YAML, ROS camera_info YAML."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..camera import Intrinsics
from ..errors import InputError
from ..fileio import read_json, write_json
from .values import read_text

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
    width, height = (_whole(d, k, source) for k in ("width", "height"))
    dist = d.get("distortion") or {}
    if not isinstance(dist, dict):
        raise InputError(f"{source}: 'distortion' must be an object with 'model' and 'coeffs'")
    model = dist.get("model", "none") or "none"
    if not isinstance(model, str):
        raise InputError(f"{source}: distortion.model must be a string, got {model!r}")
    raw = dist.get("coeffs", [])
    if not isinstance(raw, list) or not all(_is_number(c) for c in raw):
        raise InputError(f"{source}: distortion.coeffs must be a list of numbers, got {raw!r}")
    coeffs = [float(c) for c in raw]
    if model == "opencv" and not any(coeffs):
        model, coeffs = "none", []
    try:
        if all(k in d for k in ("fx", "fy", "cx", "cy")):
            for k in ("fx", "fy", "cx", "cy"):
                if not _is_number(d[k]):
                    raise InputError(f"'{k}' must be a number, got {d[k]!r}")
            return Intrinsics(width, height, float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                              model, tuple(coeffs))
        if "K" in d:
            return Intrinsics.from_K(np.asarray(d["K"], dtype=float), width, height, model, coeffs)
        if any(k in d for k in ("hfov_deg", "vfov_deg", "dfov_deg")):
            return Intrinsics.from_fov(width, height, d.get("hfov_deg"), d.get("vfov_deg"), d.get("dfov_deg"),
                                       model, coeffs)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InputError(f"{source}: bad intrinsics value ({exc})") from None
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    raise InputError(f"{source}: expected fx, fy, cx, cy (or K, or hfov_deg/vfov_deg/dfov_deg)")


def _is_number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _whole(d: dict, key: str, source: str) -> int:
    v = d.get(key)
    if isinstance(v, float) and math.isfinite(v) and v.is_integer():
        v = int(v)
    if not isinstance(v, int) or isinstance(v, bool):
        raise InputError(f"{source}: '{key}' must be a whole number of pixels (width and height are both "
                         f"needed), got {v!r}")
    return v


def read_intrinsics(path) -> Intrinsics:
    """Read BIMLoc JSON, OpenCV calibration YAML or ROS camera_info YAML (chosen by content)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: intrinsics file does not exist")
    text = read_text(path, "intrinsics file")
    if text.lstrip().startswith("{"):
        return intrinsics_from_dict(read_json(path, "intrinsics file"), str(path))
    return _read_yaml(path, text)


def write_intrinsics(path, intr: Intrinsics, **extra) -> None:
    write_json(path, {**intrinsics_to_dict(intr), **extra})


def _read_yaml(path: Path, text: str) -> Intrinsics:
    import cv2

    body = text if text.lstrip().startswith("%YAML") else "%YAML:1.0\n" + text
    try:
        return _read_fs(path, cv2, body)
    except (cv2.error, SystemError) as exc:  # FileStorage's parse errors (SystemError wraps some of them)
        detail = getattr(exc, "err", None) or str(exc).strip().splitlines()[-1]
        raise InputError(f"{path}: neither JSON nor a readable YAML calibration ({detail})") from None


def _read_fs(path: Path, cv2, body: str) -> Intrinsics:
    fs = cv2.FileStorage(body, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    if not fs.isOpened() or not fs.root().isMap():
        fs.release()
        raise InputError(f"{path}: a calibration YAML must be a mapping (image_width: …, camera_matrix: …)")
    try:
        width = _fs_int(path, fs, ("image_width", "width"))
        height = _fs_int(path, fs, ("image_height", "height"))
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
    for name, m in (("camera_matrix", K), ("distortion_coefficients", D)):
        if m is not None and (m.size > 64 or not np.isfinite(m).all()):
            raise InputError(f"{path}: {name} must hold finite numbers (at most 64), "
                             f"got {m.ravel()[:9].tolist()}")
    if K.size != 9:
        raise InputError(f"{path}: camera_matrix must hold 9 numbers (3x3), got {K.size}")
    coeffs = [] if D is None else [float(c) for c in D.ravel()]
    if model == "opencv" and len(coeffs) == 5 and not any(coeffs):
        model, coeffs = "none", []
    if model == "none":
        coeffs = []
    try:
        return Intrinsics.from_K(K.reshape(3, 3), width, height, model, coeffs)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def _fs_int(path, fs, names):
    for n in names:
        node = fs.getNode(n)
        if not node.empty():
            v = node.real()
            if math.isfinite(v) and v.is_integer() and 0 < v <= 1 << 16:
                return int(v)
            raise InputError(f"{path}: {n} must be a whole number of pixels in 1..65536, got {v!r}")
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
