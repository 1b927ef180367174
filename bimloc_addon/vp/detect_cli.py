"""``detect-vps``: line segments and the three Manhattan vanishing points of one image, as JSON.

VPS.json: ``{"vps": [{"dir_cam": [x, y, z], "px": [u, v] | null, "confidence": c, "n_segments": n}, …],
"vls": [{"a", "b", "c"}, …], "n_segments": N, "ms": {"lines": …, "vps": …}, "quality": "ok|weak|flagged",
"flag_reason": str | null, "flag_code": str | null, "R_cam_from_manhattan": 3x3}`` (the keys after "ms"
are additions to the issue's layout; see ``manhattan.ManhattanResult``). ``dir_cam``: unit direction
in the OpenCV camera frame (x right, y down, z forward, z ≥ 0); ``px``: pixel in the undistorted
(pinhole) image, null beyond ten image widths from the centre; VPs sorted by confidence; ``vls[k]`` is
the vanishing line a·u + b·v + c = 0 (pinhole pixels, a² + b² = 1) through the two VPs other than
``vps[k]``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import read_json, write_json
from ..formats.intrinsics import read_intrinsics
from ..transforms import quat_to_matrix
from .manhattan import ManhattanResult, estimate_from_pose, estimate_prior_free
from .segments import detect_segments


def add_arguments(p):
    p.add_argument("image", help="image file (any format cv2 reads)")
    p.add_argument("--intrinsics", required=True, help="intrinsics JSON/YAML of the camera that took it")
    p.add_argument("--prior-pose", help='rough camera-to-world pose in the BIM frame, "tx ty tz qx qy qz qw"')
    p.add_argument("--prior-manhattan", help="JSON 3x3 rotation (columns = world dominant directions, "
                   "third vertical), a list of rows or {\"R\": rows}; default the world axes")
    p.add_argument("--model", help="IFC model whose dominant directions (from its surfaces) stand in for "
                   "--prior-manhattan")
    p.add_argument("--min-length-px", type=float, default=20.0, help="shortest segment kept (default 20)")
    p.add_argument("--out", required=True, help="VPS.json to write")


def parse_pose(text: str) -> np.ndarray:
    """Rotation (3x3) of a "tx ty tz qx qy qz qw" camera-to-world pose."""
    try:
        values = [float(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise InputError(f"--prior-pose: expected 7 numbers 'tx ty tz qx qy qz qw', got {text!r}") from None
    if len(values) != 7 or not np.isfinite(values).all() or np.linalg.norm(values[3:]) < 1e-9:
        raise InputError(f"--prior-pose: expected 7 finite numbers 'tx ty tz qx qy qz qw', got {text!r}")
    return quat_to_matrix(values[3:])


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


def run(args) -> int:
    import cv2

    intr = read_intrinsics(args.intrinsics)
    image = cv2.imread(str(args.image), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise InputError(f"{args.image}: not an image cv2 can read")
    R_prior = parse_pose(args.prior_pose) if args.prior_pose else None
    if args.prior_manhattan and args.model:
        raise InputError("give --prior-manhattan or --model, not both")
    M = read_manhattan(args.prior_manhattan) if args.prior_manhattan else None
    if args.model:
        from ..bim.model import load_model
        from .bim_directions import dominant_directions

        M = dominant_directions(*load_model(args.model).combined()[:2])
    if M is not None and R_prior is None:
        raise InputError("--prior-manhattan and --model need --prior-pose (the world directions are seen "
                         "through it)")
    out = detect_vps(image, intr, R_prior, M, args.min_length_px)
    write_json(args.out, out)
    print(f"{args.image}: {out['n_segments']} segments, quality {out['quality']}"
          + (f" ({out['flag_reason']})" if out["flag_reason"] else "")
          + f", {out['ms']['lines']:.0f} + {out['ms']['vps']:.0f} ms -> {args.out}")
    return 0
