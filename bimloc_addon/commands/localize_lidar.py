"""``localize-lidar``: track LiDAR scans in a BIM map, write the trajectory, a per-scan report, the
as-planned/as-built deviations (JSON) and BCF 2.1 topics for them."""

from __future__ import annotations

import json


def add_arguments(p):
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--map", help="MAP.ply from bim-map (with MAP.elements.json / MAP.mesh.ply beside it)")
    src.add_argument("--model", help="MODEL.ifc (sampled into a map here)")
    p.add_argument("--density", type=float, default=50.0, help="map points per m² for --model (default 50)")
    p.add_argument("--no-map-cache", action="store_true",
                   help="build the --model map afresh (default: built once per IFC and options, cached "
                        "beside the model in MODEL.ifc.bimloc-cache/)")
    scans = p.add_mutually_exclusive_group(required=True)
    scans.add_argument("--scans", help="folder of .pcd/.ply/.bin scans (scans.txt, timestamp names, --rate)")
    scans.add_argument("--bag", help="ROS1 .bag file or ROS2 bag folder")
    p.add_argument("--topic", help="PointCloud2 topic in the bag (needed when it has several)")
    p.add_argument("--rate", type=float, help="scan rate (Hz) for numbered scan files")
    init = p.add_mutually_exclusive_group(required=True)
    init.add_argument("--init", help="INIT.txt (TUM): its first pose is the first scan's sensor pose")
    init.add_argument("--init-pairs", help='PAIRS.json {"pairs": [{"source": scan xyz, "target": BIM xyz}]}')
    init.add_argument("--global-init", action="store_true", help="find the first pose by FPFH + RANSAC")
    p.add_argument("--odometry", help="TUM odometry/IMU prior: its relative motion predicts")
    p.add_argument("--voxel", type=float, default=0.3, help="scan subsampling grid, m (default 0.3)")
    p.add_argument("--max-points", type=int, default=1500, help="points per scan for ICP (default 1500)")
    p.add_argument("--no-deskew", action="store_true", help="ignore per-point times")
    p.add_argument("--out", required=True, help="TRAJ.txt (TUM, sensor-to-world, localized scans)")
    p.add_argument("--report", help="REPORT.json: every scan with fitness, RMSE, time and state")
    p.add_argument("--deviations", help="DEVIATIONS.json: deviating elements and not-in-BIM clusters")
    p.add_argument("--bcf", help="DEVIATIONS.bcfzip: one BCF 2.1 topic per deviating element")


def run(args) -> int:
    from ..fileio import write_json
    from ..formats.trajectory import write_tum
    from ..lidar.icp import IcpConfig
    from ..lidar.pipeline import deviations_json, load_map, localize, open_sequence
    from ..lidar.tracker import TrackerConfig
    from ..progress import ProgressLine

    bim_map = load_map(args.map, args.model, args.density, cache=not args.no_map_cache)
    scans, total = open_sequence(args.scans, args.bag, args.topic, args.rate)
    cfg = TrackerConfig(voxel_m=args.voxel, max_points=args.max_points, deskew=not args.no_deskew,
                        icp=IcpConfig())
    want_dev = bool(args.deviations or args.bcf or args.report)
    result = localize(bim_map, scans, args.init, args.init_pairs, args.global_init, cfg, args.odometry,
                      deviations=want_dev, progress=ProgressLine(), total=total)
    write_tum(args.out, result.trajectory, header="localize-lidar: sensor-to-world poses in the BIM frame")
    if args.report:
        write_json(args.report, {"map": args.map or args.model, "scans_from": args.scans or args.bag,
                                 **result.report()})
    if args.deviations:
        write_json(args.deviations, deviations_json(result.deviations))
    if args.bcf:
        from ..lidar.bcf import write_bcf

        write_bcf(args.bcf, result.deviations, bim_map, result.trajectory)
    print(json.dumps({**result.summary(),
                      "deviating_elements": [{"guid": e["guid"], "name": e["name"], "offset_m": e["offset_m"]}
                                             for e in (result.deviations or {}).get("elements", [])],
                      "not_in_bim_clusters": len((result.deviations or {}).get("not_in_bim", [])),
                      "not_in_bim_surfaces": [f"{s['kind']} at {s['z_m']:.2f} m" for s in result.surfaces]}))
    return 0
