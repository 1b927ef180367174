"""``place-objects``: detections of a fixed camera -> object positions in the BIM (OBJECTS.csv + .json)."""

from __future__ import annotations

import json
from pathlib import Path


def add_arguments(p):
    p.add_argument(
        "--camera", required=True, help="CAMERA.json: intrinsics plus T_wc or position + yaw/pitch/roll"
    )
    p.add_argument(
        "--detections",
        required=True,
        help="COCO JSON, MOTChallenge CSV, YOLO txt (file or folder), 'hog', or a YOLO .onnx model "
        "(the last two run on --video)",
    )
    p.add_argument(
        "--out", required=True, help="OBJECTS.csv (a .json with tracks and the report is written beside)"
    )
    floor = p.add_mutually_exclusive_group()
    floor.add_argument("--model", help="IFC model: the floor is its slabs under the camera (raycast)")
    floor.add_argument(
        "--floor-z", type=float, default=0.0, help="without a model: the floor plane z (m, default 0)"
    )
    p.add_argument(
        "--storey", help="with --model: the storey whose slabs are the floor (default: the camera's)"
    )
    p.add_argument(
        "--calibration",
        help="POINTS.csv of surveyed floor points (u_px, v_px, x, y, z): solves the "
        "pose when the camera file has none, else fits a correction",
    )
    p.add_argument("--video", help="video file, image folder or camera device (frames and timestamps)")
    p.add_argument("--classes", help="CLASSES.json: class -> {radius_m, height_m}")
    p.add_argument(
        "--smoothing",
        type=float,
        default=1.0,
        help="alpha of the track filter: 1 = raw positions (default), smaller = smoother",
    )
    p.add_argument(
        "--first-frame",
        type=int,
        help="the detections' number of the video's first frame (default: MOT 1, COCO its lowest, else 0)",
    )
    p.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0 = all)")


def run(args) -> int:
    from ..mapping.frames import open_frames
    from ..mapping.pipeline import write_objects_csv, write_objects_json
    from ..mapping.session import LiveSession, build_placer, open_detections
    from ..progress import ProgressLine

    setup = build_placer(
        args.camera,
        args.model,
        args.floor_z,
        args.calibration,
        args.classes,
        args.storey,
        smoothing=args.smoothing,
    )
    intr = setup.camera.intrinsics
    frames = open_frames(args.video) if args.video else None
    dets, detector = open_detections(args.detections, intr.width, intr.height)
    if dets is not None and args.first_frame is not None:
        dets.first_frame = args.first_frame
    if detector is not None and frames is None:
        from ..errors import InputError

        raise InputError(f"--detections {args.detections} runs a detector: give the frames with --video")
    session = LiveSession(setup.placer, frames, dets, detector)
    progress = ProgressLine()
    total = len(dets.frames) if dets is not None and frames is None else 0
    while session.step() is not None:
        progress(session.log.n_frames, total, "placing objects")
        if args.max_frames and session.log.n_frames >= args.max_frames:
            break
    log = session.log
    out = Path(args.out)
    write_objects_csv(out, log.rows)
    summary = {
        "frames": log.n_frames,
        "rows": len(log.rows),
        "tracks": len(log.tracks()),
        "n_skipped": len(log.skipped),
        **setup.report,
    }
    write_objects_json(out.with_suffix(".json"), log, summary)
    for s in log.skipped[:10]:
        print(f"skipped frame {s['frame']} box {s['index']} ({s['class']}): {s['reason']}")
    if len(log.skipped) > 10:
        print(f"… {len(log.skipped) - 10} more skipped boxes listed in {out.with_suffix('.json')}")
    print(json.dumps(summary, indent=1, default=str))
    return 0
