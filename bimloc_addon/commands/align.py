"""``align``: the similarity that puts a cloud (and its trajectory) onto a BIM map, written as TRANSFORM.json.

Steps run in order: point pairs (``--pairs``) or global registration (``--global``) propose the initial
alignment, ``--icp`` refines it; with neither, ``--init`` (a TRANSFORM.json) or identity starts ICP.
"""

from __future__ import annotations

import json
import math

import numpy as np

from .. import align
from ..errors import InputError
from ..fileio import finite_or_null
from ..formats.clouds import SUFFIXES, read_cloud, write_cloud
from ..formats.trajectory import read_trajectory, write_tum
from ..progress import ProgressLine


def add_arguments(p):
    p.add_argument("--source", required=True, help=f"the cloud to move ({', '.join(SUFFIXES)})")
    p.add_argument("--target", required=True, help="the BIM map: a cloud, or an IFC model (sampled)")
    p.add_argument("--pairs", help='PAIRS.json {"pairs": [{"source": [x,y,z], "target": [x,y,z]}, ...]}')
    p.add_argument("--scale", action="store_true", help="estimate a scale too (point pairs; SLAM clouds)")
    p.add_argument("--icp", action="store_true", help="refine with point-to-plane ICP against the map")
    p.add_argument("--global", dest="global_", action="store_true",
                   help="find the alignment without picks (gravity-aware search of heading, position and "
                        "storey; the cloud must be Z-up, or give --level); writes rival alignments and "
                        "'ambiguous' to TRANSFORM.json")
    p.add_argument("--global-method", choices=("gravity", "fpfh"), default="gravity",
                   help="gravity: 4-DOF plan-view search (default); fpfh: FPFH + RANSAC, 6-DOF")
    p.add_argument("--level", action="store_true",
                   help="level the cloud from its floors and ceilings first (no IMU gravity)")
    p.add_argument("--scales", default="1",
                   help="scales to search with --global, e.g. 0.8,0.9,1,1.1,1.25 (monocular SLAM)")
    p.add_argument("--init", help="a TRANSFORM.json to start ICP from")
    p.add_argument("--voxels", default=",".join(map(str, align.DEFAULT_VOXELS_M)),
                   help="ICP voxel sizes, coarse to fine, metres (default %(default)s)")
    p.add_argument("--global-voxel", type=float, default=0.15, help="FPFH/RANSAC voxel size, m")
    p.add_argument("--map-spacing", type=float, default=0.05, help="IFC sampling spacing, m")
    p.add_argument("--trajectory", help="a trajectory of the source (any format) to move with it")
    p.add_argument("--trajectory-out", help="where to write the moved trajectory (TUM)")
    p.add_argument("--cloud-out", help="where to write the moved cloud")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="TRANSFORM.json")


def _positive_list(text: str, option: str) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise InputError(f"{option} must be comma-separated numbers (metres), got {text!r}") from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise InputError(f"{option} must be numbers > 0 (metres), got {text!r}")
    return values


def run(args) -> int:
    if not (args.pairs or args.icp or args.global_):
        raise InputError("give --pairs, --global and/or --icp")
    voxels = _positive_list(args.voxels, "--voxels")
    for name in ("global_voxel", "map_spacing"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"--{name.replace('_', '-')} must be a number > 0 (metres), got {v}")
    source = read_cloud(args.source)
    result = None
    if args.pairs:
        result = align.solve_pairs(*align.read_pairs(args.pairs), with_scale=args.scale)
    elif args.init:
        result = align.read_transform(args.init)
    if result is not None and result.warnings:
        for w in result.warnings:
            print(f"warning: {w}")
    gravity = args.global_ and not args.pairs and args.global_method == "gravity"
    need_map = args.icp or (args.global_ and not gravity)
    target_pts, target_nrm = align.load_map(args.target, args.map_spacing) if need_map else (None, None)
    if gravity:
        from ..align_global import global_align, load_global_map

        try:
            scales = tuple(float(s) for s in args.scales.split(","))
        except ValueError:
            raise InputError(f"--scales: numbers separated by commas, not {args.scales!r}") from None
        sensor = read_trajectory(args.trajectory).positions if args.trajectory else None
        result = global_align(source.points, load_global_map(args.target), sensor=sensor, scales=scales,
                              level=args.level, seed=args.seed, progress=ProgressLine()).result
    elif args.global_ and not args.pairs:
        result = align.global_registration(source.points, target_pts, voxel_m=args.global_voxel,
                                           seed=args.seed, target_normals=target_nrm)
    if args.icp:
        init = None if result is None else result.matrix
        refined = align.icp(source.points, target_pts, target_nrm, init=init, voxels_m=voxels,
                            progress=ProgressLine())
        if result is not None:  # keep what the proposal knew (residuals, rivals, confidence, warnings)
            refined.method = f"{result.method}+icp"
            for key in ("residuals_m", "confidence", "ambiguous", "ambiguity", "hypotheses", "warnings"):
                setattr(refined, key, getattr(result, key))
        result = refined
    align.write_transform(args.out, result)
    if args.cloud_out:
        write_cloud(args.cloud_out, source.transformed(result.matrix))
    if args.trajectory:
        if not args.trajectory_out:
            raise InputError("--trajectory needs --trajectory-out")
        write_tum(args.trajectory_out, read_trajectory(args.trajectory).transformed(world=result.matrix),
                  header=f"aligned with {args.out} ({result.method})")
    summary = {"method": result.method, "scale": result.scale, "rmse_m": result.rmse_m,
               "fitness": result.fitness, "translation_m": np.round(result.matrix[:3, 3], 6).tolist()}
    if result.confidence is not None:
        summary.update(confidence=round(result.confidence, 4), ambiguous=result.ambiguous,
                       hypotheses=len(result.hypotheses))
    print(json.dumps(finite_or_null(summary)))
    if result.ambiguous:
        print(f"AMBIGUOUS: {result.ambiguity}. {args.out} lists {len(result.hypotheses)} rival alignments "
              "under 'hypotheses' (best first); check the result, choose another (Align panel), or add a "
              "point pair (--pairs) to decide.")
    return 0
