"""``camera-info``: read or build intrinsics and print them, with FOV consistency for FOV inputs."""

from __future__ import annotations

import json

from ..camera import Intrinsics, fov_consistency
from ..formats.intrinsics import intrinsics_to_dict, read_intrinsics, write_intrinsics


def add_arguments(p):
    p.add_argument("file", nargs="?", help="intrinsics JSON, OpenCV calibration YAML or ROS camera_info YAML")
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--hfov-deg", type=float)
    p.add_argument("--vfov-deg", type=float)
    p.add_argument("--dfov-deg", type=float)
    p.add_argument("--realsense-d435i", action="store_true", help="nominal D435i colour camera at 640x480")
    p.add_argument("--out", help="write the intrinsics JSON here")


def run(args) -> int:
    from ..errors import InputError

    report = {}
    if args.file:
        intr = read_intrinsics(args.file)
    elif args.realsense_d435i:
        intr = Intrinsics.realsense_d435i_color()
    elif args.width and args.height and (args.hfov_deg or args.vfov_deg or args.dfov_deg):
        intr = Intrinsics.from_fov(args.width, args.height, args.hfov_deg, args.vfov_deg, args.dfov_deg)
        report["fov_consistency"] = fov_consistency(args.width, args.height, args.hfov_deg, args.vfov_deg,
                                                    args.dfov_deg)
    else:
        raise InputError("give an intrinsics file, --realsense-d435i, or --width --height with a FOV")
    h, v, d = intr.fov_deg()
    print(json.dumps({**intrinsics_to_dict(intr), "fov_deg": {"h": h, "v": v, "d": d}, **report}, indent=1))
    if args.out:
        write_intrinsics(args.out, intr)
    return 0
