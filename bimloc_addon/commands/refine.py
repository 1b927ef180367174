"""``refine``: correct rough camera poses against the BIM from their keyframes (REFINED.txt, REPORT.json,
optionally a COLMAP text model of the refined cameras)."""

from __future__ import annotations


def add_arguments(p):
    p.add_argument("--model", required=True, help="IFC model")
    p.add_argument("--frames", required=True, help="keyframe folder (rgb.txt or images named by timestamp)")
    p.add_argument("--poses", required=True, help="rough poses, TUM")
    p.add_argument("--intrinsics", required=True, help="camera intrinsics (JSON, OpenCV or ROS YAML)")
    p.add_argument("--out", required=True, help="refined poses, TUM (every input pose)")
    p.add_argument("--method", default="direct", choices=("direct", "seed"))
    p.add_argument("--depth", help="depth folder (depth.txt or PNGs named like the keyframes)")
    p.add_argument("--depth-scale", type=float, default=1000.0, help="depth units per metre (1000: mm)")
    p.add_argument("--report", help="REPORT.json with per-frame figures and a summary")
    p.add_argument("--colmap", help="also write a COLMAP text model (cameras.txt, images.txt) here")
    p.add_argument("--rough-rotation-error-deg", type=float, default=6.0,
                   help="the rough poses' expected rotation error: a VP correction turning the camera "
                   "further is kept only when the BIM's edges back it (default 6)")
    p.add_argument("--keyframes", metavar="START:STOP",
                   help="refine only these keyframes (0-based, in time order, STOP excluded; the output "
                   "still holds every input pose): how `run --refine-chunk` splits a refine step")


def run(args) -> int:
    from ..progress import ProgressLine
    from ..vp.refine_run import keyframe_range, prepare, write_outputs

    progress = ProgressLine()
    keyframes = keyframe_range(args.keyframes) if args.keyframes else None
    run_ = prepare(args.model, args.frames, args.poses, args.intrinsics, args.method, args.depth,
                   args.depth_scale, progress=progress, keyframes=keyframes)
    run_.refiner.expected_rotation_error_deg = args.rough_rotation_error_deg
    run_.run(progress)
    _, report = write_outputs(run_, args.out, args.report, args.colmap)
    s = report["summary"]

    def fmt(v, unit=""):
        return "n/a" if v is None else f"{v:.1f}{unit}"

    print(f"refine ({s['method']}): {s['n_refined']} refined, {s['n_flagged']} flagged, "
          f"{s['n_skipped']} skipped; "
          f"Δd {fmt(s['mean_delta_d_px_before'], ' px')} -> {fmt(s['mean_delta_d_px_after'], ' px')} "
          f"({fmt(s['delta_d_reduction_pct'], '%')} less), "
          f"Δθ {fmt(s['delta_theta_reduction_pct'], '%')} less; "
          f"{fmt(s['median_ms_per_keyframe'], ' ms')} per keyframe -> {args.out}")
    return 0
