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

import numpy as np

from ..errors import InputError
from ..fileio import write_json
from ..formats.intrinsics import read_intrinsics
from ..transforms import quat_to_matrix
from ..vp.detect import detect_vps, read_manhattan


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
        from ..vp.bim_directions import dominant_directions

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
