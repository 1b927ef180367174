"""``render-keyframes --model M.ifc --poses P.txt --intrinsics K.json --out DIR [--engine ENGINE]``: BIM
keyframes at camera poses (``render/keyframes.py`` describes the files), keyframes.json beside them;
``--engine`` fast (raycast, here) or workbench/cycles (Blender's renderer, handed in by the front door)."""

from __future__ import annotations

from pathlib import Path

from ..render.keyframes import ENGINES, render_keyframes


def add_arguments(p):
    p.add_argument("--model", required=True, help="IFC model")
    p.add_argument("--poses", required=True, help="camera poses, TUM")
    p.add_argument("--intrinsics", required=True, help="camera intrinsics (JSON, OpenCV or ROS YAML)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--engine", default="fast", choices=ENGINES)
    p.add_argument("--samples", type=int, default=4, help="Cycles samples")


def run(args, blender) -> int:
    import time

    from ..bim.model import load_model
    from ..fileio import write_json
    from ..formats.intrinsics import read_intrinsics
    from ..formats.trajectory import read_tum
    from ..progress import ProgressLine

    intr = read_intrinsics(args.intrinsics)
    traj = read_tum(args.poses)
    model = load_model(args.model)
    t0 = time.perf_counter()
    records = render_keyframes(model, intr, traj.timestamps, traj.poses, args.out, args.engine, args.samples,
                               progress=ProgressLine(), render_views=blender.render_views)
    dt = time.perf_counter() - t0
    write_json(Path(args.out) / "keyframes.json", {"engine": args.engine, "frames": records,
                                                    "ms_per_frame": 1e3 * dt / max(len(records), 1)})
    ms = 1e3 * dt / max(len(records), 1)
    print(f"render-keyframes ({args.engine}): {len(records)} keyframes, {ms:.0f} ms each -> {args.out}")
    return 0
