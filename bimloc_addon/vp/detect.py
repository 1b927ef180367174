"""One image's line segments and Manhattan vanishing points as the VPS.json dict (``detect-vps``, the
demo), and the 3x3 world-direction file ``--prior-manhattan`` reads. The layout is described in
``commands/detect_vps.py``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import read_json
from .manhattan import ManhattanResult, estimate_from_pose, estimate_prior_free
from .segments import detect_segments


def read_manhattan(path) -> np.ndarray:
    """3x3 rotation from JSON (rows, or an object with "R"); checked orthonormal to 1e-3."""
    path = Path(path)
    data = read_json(path, "Manhattan rotation file")
    if isinstance(data, dict):
        data = data.get("R", data.get("directions"))
    try:
        M = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError):
        M = np.zeros(0)
    if M.shape != (3, 3) or not np.allclose(M.T @ M, np.eye(3), atol=1e-3) or np.linalg.det(M) < 0:
        raise InputError(f"{path}: expected a 3x3 rotation matrix (rows, columns = world directions, det +1)")
    return M


def result_to_json(res: ManhattanResult, ms: dict) -> dict:
    order = sorted(range(3), key=lambda k: -res.vps[k].confidence)
    vps = [{"dir_cam": res.vps[k].dir_cam.tolist(),
            "px": None if res.vps[k].px is None else res.vps[k].px.tolist(),
            "confidence": res.vps[k].confidence, "n_segments": res.vps[k].n_segments} for k in order]
    vls = [{"a": res.vls[k].a, "b": res.vls[k].b, "c": res.vls[k].c} for k in order]
    return {"vps": vps, "vls": vls, "n_segments": res.n_segments, "ms": ms, "quality": res.quality,
            "flag_reason": res.flag_reason, "flag_code": res.flag_code,
            "R_cam_from_manhattan": res.R_cam_from_manhattan.tolist()}


def detect_vps(image, intr, R_wc_prior=None, M_world=None, min_length_px: float = 20.0) -> dict:
    """Segments and VPs of one image as the VPS.json dict (with the stage times)."""
    t0 = time.perf_counter()
    segs = detect_segments(image, intr, min_length_px=min_length_px)
    t1 = time.perf_counter()
    if R_wc_prior is not None:
        res = estimate_from_pose(segs, R_wc_prior, M_world)
    else:
        res = estimate_prior_free(segs)
    t2 = time.perf_counter()
    return result_to_json(res, {"lines": 1000 * (t1 - t0), "vps": 1000 * (t2 - t1)})
