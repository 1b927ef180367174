"""LiDAR localization in the BIM map: accuracy and time per scan on a simulated VLP-16 sequence from the
AS-BUILT box corridor (column 0 moved 0.7 m, a crate of clutter), side by side in one run with

- a plain open3d point-to-plane ICP loop (legacy registration, 0.25 m voxels, no robust kernel, no
  normal gating),
- small_gicp (PyPI) point-to-plane ICP and GICP against the same map,
- KISS-ICP (PyPI), which is LiDAR odometry without a map (started at the true first pose),

all with the same constant-velocity prediction where they take one, one thread each where settable.
KISS-ICP and small_gicp are optional bench-only packages: install them beside the venv with
``uv pip install --python .venv/bin/python --target out/bench-pkgs --no-deps kiss-icp==1.3.0
small-gicp==1.0.1 pydantic-settings python-dotenv`` (they are left out when absent).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from bench.common import ROOT, write_section

N_SCANS = 200  # 20 s at 10 Hz, 20 m along the corridor past the moved column and the crate
BENCH_PKGS = ROOT / "out" / "bench-pkgs"
OURS = "bimloc (robust, normal-gated, degeneracy-aware)"
COLUMN_X = (5.0, 8.5)  # sensor positions from which the moved column is in view at close range


def _synth_sequence(folder: Path):
    """The synth corridor's scans (``synth --preset corridor``), its map sampled from its IFC."""
    from bimloc_addon.formats.trajectory import read_tum
    from bimloc_addon.lidar.map import map_from_model
    from bimloc_addon.lidar.pipeline import open_sequence

    gt = read_tum(folder / "scans_gt.txt")
    scans = list(open_sequence(folder / "scans.txt")[0])
    manifest = json.loads((folder / "manifest.json").read_text())
    moved = [d["planned_center_m"][:2] for d in manifest["deviations"] if d["kind"] == "moved"]
    return (map_from_model(folder / "model.ifc", density_pts_m2=100.0), gt.timestamps, gt.poses, scans,
            np.array(moved[0]) if moved else None)


def _sequence():
    from bimloc_addon.lidar.map import ElementInfo, map_from_mesh
    from bimloc_addon.lidar.simulate import box_corridor, corridor_walk, simulate_sequence
    from bimloc_addon.render.raycast import MeshScene

    v, f, fe, elements = box_corridor(as_built=False)
    info = {i: ElementInfo(i, g, c, None, n) for i, (n, c, g) in elements.items()}
    bim_map = map_from_mesh(v, f, fe, info, density_pts_m2=50.0)
    ts, gt = corridor_walk(N_SCANS, speed_m_s=1.0, start_x=1.0)
    world = MeshScene(*box_corridor(as_built=True)[:3])
    return bim_map, ts, gt, simulate_sequence(world, ts, gt, seed=0), None


def _predict(poses):
    if len(poses) < 2:
        return poses[-1]
    return poses[-1] @ np.linalg.inv(poses[-2]) @ poses[-1]


def run_bimloc(bim_map, scans, T0):
    from bimloc_addon.lidar.tracker import Tracker

    tracker = Tracker(bim_map, T0)
    poses, times, cpu = [], [], []
    for scan in scans:
        t, c = time.perf_counter(), time.process_time()
        _, T = tracker.step(scan)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        poses.append(T if T is not None else (poses[-1] if poses else T0))
    # the first scan includes the initial search
    return np.array(poses), np.array(times[1:]), np.array(cpu[1:])


def run_open3d(bim_map, scans, T0):
    import open3d as o3d

    reg = o3d.pipelines.registration
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(bim_map.points))
    target.normals = o3d.utility.Vector3dVector(bim_map.normals)
    poses, times, cpu = [T0], [], []
    for scan in scans:
        t, c = time.perf_counter(), time.process_time()
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(scan.points)).voxel_down_sample(0.25)
        res = reg.registration_icp(src, target, 0.5, _predict(poses),
                                   reg.TransformationEstimationPointToPlane(),
                                   reg.ICPConvergenceCriteria(1e-6, 1e-6, 30))
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        poses.append(np.asarray(res.transformation).copy())
    return np.array(poses[1:]), np.array(times[1:]), np.array(cpu[1:])


def run_small_gicp(bim_map, scans, T0, kind):
    import small_gicp

    target, tree = small_gicp.preprocess_points(bim_map.points, downsampling_resolution=0.1, num_threads=1)
    poses, times, cpu = [T0], [], []
    for scan in scans:
        t, c = time.perf_counter(), time.process_time()
        source, _ = small_gicp.preprocess_points(scan.points, downsampling_resolution=0.25, num_threads=1)
        res = small_gicp.align(target, source, tree, init_T_target_source=_predict(poses),
                               registration_type=kind, max_correspondence_distance=0.5, num_threads=1,
                               max_iterations=30)
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        poses.append(np.asarray(res.T_target_source).copy())
    return np.array(poses[1:]), np.array(times[1:]), np.array(cpu[1:])


def run_kiss_icp(scans, T0):
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    cfg = KISSConfig()
    cfg.data.deskew = False
    cfg.data.max_range = 100.0
    cfg.data.min_range = 0.5
    cfg.registration.max_num_threads = 1
    cfg.mapping.voxel_size = 100.0 / 100.0  # KISS-ICP's default rule: max_range / 100
    odom = KissICP(cfg)
    poses, times, cpu = [], [], []
    for scan in scans:
        t, c = time.perf_counter(), time.process_time()
        odom.register_frame(scan.points, np.zeros(len(scan.points)))
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        poses.append(T0 @ np.asarray(odom.last_pose).copy())
    return np.array(poses), np.array(times[1:]), np.array(cpu[1:])


def _accuracy(ts, gt, poses, deviation_xy=None, near_m: float = 2.0):
    """ATE figures and the largest frame-to-frame error jump where the sensor is nearest the moved
    element (within ``near_m`` of its closest approach to the planned centre; the box corridor's column
    span without one)."""
    from bimloc_addon.formats.trajectory import Trajectory
    from bimloc_addon.metrics import evaluate

    ev = evaluate(Trajectory(ts, gt), Trajectory(ts, poses))
    err = poses[:, :3, 3] - gt[:, :3, 3]
    if deviation_xy is None:
        near = (gt[1:, 0, 3] > COLUMN_X[0]) & (gt[1:, 0, 3] < COLUMN_X[1])
    else:
        dist = np.linalg.norm(gt[1:, :2, 3] - deviation_xy, axis=1)
        near = dist < dist.min() + near_m
    jumps = np.linalg.norm(np.diff(err, axis=0), axis=1)
    return {"ate_trans_rmse_m": ev["ate_trans_m"]["rmse"], "ate_trans_max_m": ev["ate_trans_m"]["max"],
            "ate_rot_rmse_deg": ev["ate_rot_deg"]["rmse"], "ate_rot_max_deg": ev["ate_rot_deg"]["max"],
            "max_jump_near_deviation_m": float(jumps[near].max()) if near.any() else float("nan"),
            "max_jump_m": float(jumps.max())}


def _methods(bim_map, scans, T0):
    methods = {OURS: lambda: run_bimloc(bim_map, scans, T0),
               "open3d point-to-plane loop": lambda: run_open3d(bim_map, scans, T0)}
    missing = []
    try:
        import small_gicp  # noqa: F401

        methods["small_gicp PLANE_ICP"] = lambda: run_small_gicp(bim_map, scans, T0, "PLANE_ICP")
        methods["small_gicp GICP"] = lambda: run_small_gicp(bim_map, scans, T0, "GICP")
    except ImportError as exc:
        missing.append(f"small_gicp ({exc})")
    try:
        import kiss_icp  # noqa: F401

        methods["KISS-ICP (odometry, no map)"] = lambda: run_kiss_icp(scans, T0)
    except ImportError as exc:
        missing.append(f"kiss-icp ({exc})")
    return methods, missing


def main():
    if BENCH_PKGS.is_dir() and str(BENCH_PKGS) not in sys.path:
        sys.path.append(str(BENCH_PKGS))
    sequences = {"box corridor": _sequence()}
    synth = Path(os.environ.get("BIMLOC_SYNTH_CORRIDOR", ROOT / "out" / "demo" / "scene"))
    if (synth / "scans.txt").is_file():
        sequences["synth corridor"] = _synth_sequence(synth)
    rows, data = [], {"sequences": {}}
    for seq_name, (bim_map, ts, gt, scans, deviation_xy) in sequences.items():
        n_points = float(np.mean([len(s) for s in scans]))
        methods, missing = _methods(bim_map, scans, gt[0])
        seq = data["sequences"][seq_name] = {"n_scans": len(scans), "points_per_scan": n_points,
                                             "methods": {}, "missing": missing}
        base = None
        for name, fn in methods.items():
            print(f"  {seq_name}: {name} ...", flush=True)
            poses, times = fn()[:2]
            acc = _accuracy(ts, gt, poses, deviation_xy)
            ms = 1e3 * float(np.median(times))
            base = base or ms
            seq["methods"][name] = {**acc, "median_ms": ms, "mean_ms": 1e3 * float(np.mean(times)),
                                    "p95_ms": 1e3 * float(np.percentile(times, 95))}
            rows.append(f"| {seq_name} ({len(scans)} scans, {n_points:.0f} pts) | {name} | {ms:.1f} | "
                        f"{1e3 * np.percentile(times, 95):.1f} | {ms / base:.2f} | "
                        f"{acc['ate_trans_rmse_m']:.4f} | {acc['ate_trans_max_m']:.4f} | "
                        f"{acc['ate_rot_rmse_deg']:.3f} | {acc['max_jump_near_deviation_m']:.4f} |")
    table = ("| sequence | method | median ms/scan | p95 ms | time ratio to bimloc | ATE trans RMSE m | "
             "ATE max m | ATE rot RMSE ° | max jump near the moved column m |\n"
             "|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows))
    goals = []
    for seq_name, seq in data["sequences"].items():
        ours = seq["methods"][OURS]
        goals.append(f"{seq_name}: translation RMSE {ours['ate_trans_rmse_m']:.4f} m (goal ≤ 0.03), "
                     f"rotation RMSE {ours['ate_rot_rmse_deg']:.3f}° (≤ 0.3), largest jump where the "
                     f"deviation is {ours['max_jump_near_deviation_m']:.4f} m (≤ 0.1), "
                     f"{ours['median_ms']:.1f} ms per scan median (≤ 20).")
    goals = ("Goals: " + " ".join(goals) + " The paper (libpointmatcher, real VLP-16 against LiDAR "
             "odometry): 0.14–0.17 m, 0.64–2.50°.")
    missing = sorted({m for seq in data["sequences"].values() for m in seq["missing"]})
    notes = " ".join("""Simulated VLP-16 scans (16 beams ±15°, 0.2° azimuth, 3 cm range noise) from the
        AS-BUILT worlds; the maps are the PLANNED buildings. Box corridor: `lidar/simulate.py`, 20 m of walk
        past a column moved 0.7 m and a crate, map at 50 points/m². Synth corridor: `synth --preset corridor`
        (column moved 0.7 m, clutter; `--small` for out/demo/scene), map from its IFC at 100 points/m², run
        when `BIMLOC_SYNTH_CORRIDOR` (default out/demo/scene) holds one; its jump check covers the scans
        within 2 m of the walk's closest approach to the moved column. A scan a tracker declares lost keeps
        the previous pose in these figures. Errors by `metrics.evaluate` against the simulated
        poses, no alignment (KISS-ICP starts at the true first pose; it is odometry without the map). Times
        per scan exclude the first scan and include each method's own subsampling; one thread where the
        method allows it. Ratios within one run are the comparison.""".split())
    if missing:
        notes += f" Not run: {', '.join(missing)}."
    write_section("lidar", "LiDAR localization in the BIM map (VLP-16, synthetic)",
                  f"{table}\n\n{goals}\n\n{notes}", data)
    print(table)
    print(goals)


if __name__ == "__main__":
    main()
