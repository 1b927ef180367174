"""``evaluate``: ATE and RPE of an estimated trajectory against a reference, as evo computes them."""

from __future__ import annotations

import json
import math

from ..errors import InputError
from ..fileio import finite_or_null, write_json
from ..formats.trajectory import detect_format, read_euroc, read_kitti, read_trajectory, stamp_order
from ..metrics import ALIGN_MODES, evaluate


def add_arguments(p):
    p.add_argument("--ref", required=True, help="reference trajectory (TUM, KITTI, EuRoC CSV, RTAB-Map)")
    p.add_argument("--est", required=True, help="estimated trajectory")
    p.add_argument("--format", choices=("tum", "kitti", "euroc"),
                   help="as evo: tum (both TUM), kitti (pair by line), euroc (EuRoC CSV reference, TUM "
                        "estimate); detected from the files when omitted")
    p.add_argument("--align", choices=ALIGN_MODES, default="none",
                   help="Umeyama alignment of the estimate: none, se3 (evo -a), sim3 (evo -as)")
    p.add_argument("--delta", type=float, default=1.0, help="RPE pair distance (default 1)")
    p.add_argument("--delta-unit", choices=("frames", "m"), default="frames")
    p.add_argument("--max-diff", type=float, default=0.01, help="timestamp association tolerance, s")
    p.add_argument("--offset", type=float, default=0.0, help="seconds added to the estimate's timestamps")
    p.add_argument("--out", required=True, help="RESULT.json")


def run(args) -> int:
    fmt = args.format
    if fmt is None:
        fmt_ref, fmt_est = detect_format(args.ref), detect_format(args.est)
        fmt = "kitti" if "kitti" in (fmt_ref, fmt_est) else None
    # as evo 1.38.1 reads them: every row in file order, repeated stamps kept (evo's binary search then
    # picks one of a run of equal stamps), unsorted ones matched by linear search
    if fmt == "kitti":
        ref, est = read_kitti(args.ref), read_kitti(args.est)
    elif fmt == "euroc":
        ref, est = read_euroc(args.ref, as_is=True), read_trajectory(args.est, "tum", as_is=True)
    elif fmt == "tum":
        ref, est = read_trajectory(args.ref, "tum", as_is=True), read_trajectory(args.est, "tum", as_is=True)
    else:
        ref, est = read_trajectory(args.ref, as_is=True), read_trajectory(args.est, as_is=True)
    if not args.max_diff >= 0 or not math.isfinite(args.max_diff) or not math.isfinite(args.offset):
        raise InputError(f"--max-diff must be a finite number >= 0 and --offset finite, got {args.max_diff}, "
                         f"{args.offset}")
    if not math.isfinite(args.delta):
        raise InputError(f"--delta must be a finite number, got {args.delta}")
    result = evaluate(ref, est, align=args.align, delta=args.delta, delta_unit=args.delta_unit,
                      max_diff_s=args.max_diff, by_index=(fmt == "kitti"), offset_s=args.offset)
    order = {"ref": stamp_order(ref.timestamps), "est": stamp_order(est.timestamps),
             "dropped": 0,
             "handling": "kept, as evo 1.38.1 reads them: no row is dropped; each stamp of the shorter "
                         "trajectory pairs with the one evo's nearest-stamp search picks in the longer"}
    write_json(args.out, {"ref": str(args.ref), "est": str(args.est), "format": fmt or "detected",
                          "timestamps": order, **result})
    summary = {k: {"rmse": result[k]["rmse"], "max": result[k]["max"]}
               for k in ("ate_trans_m", "ate_rot_deg", "rpe_trans_m", "rpe_rot_deg")}
    summary = {"pairs": result["pairs"], **summary, "scale": result["align"]["scale"]}
    print(json.dumps(finite_or_null(summary)))
    return 0
