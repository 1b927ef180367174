"""LiDAR tracking on the office storey (lidar/office.py: 55 k triangles, 519 elements, map at 100 points/m²;
moved-wall, furniture, people, missing-floor; the first 300 VLP-16 scans) with BLAS on one thread inside
``Tracker.step`` (threads.py, the default) against BLAS on its own thread count, in one run.

Per scan: the tracker's CPU time (``time.process_time``, all threads) and wall time, median and p95,
deviations off (they run after the tracker's clock stops). Scans come from out/bench-cache
(bench_lidar_walks).
"""

from __future__ import annotations

import os
from unittest import mock

import numpy as np

from bench.bench_lidar_walks import SWITCHES, _accuracy, _office_map, _scans
from bench.common import write_section

N_SCANS = int(os.environ.get("BIMLOC_BENCH_SCANS", "300"))


def _run(bim_map, ts, gt, scans, T0) -> dict:
    from bimloc_addon.lidar.pipeline import localize

    load = os.getloadavg()[0]
    res = localize(bim_map, scans, init_pose=T0, deviations=False)
    cpu = np.array([r.cpu_ms for r in res.reports[1:]])
    wall = np.array([r.time_ms for r in res.reports[1:]])
    states = [r.state for r in res.reports]
    ok = np.array([s != "lost" for s in states])
    poses = np.repeat(gt[:1], len(ts), axis=0).copy()
    poses[ok] = res.trajectory.poses
    return {"cpu_ms_median": float(np.median(cpu)), "cpu_ms_p95": float(np.percentile(cpu, 95)),
            "wall_ms_median": float(np.median(wall)), "wall_ms_p95": float(np.percentile(wall, 95)),
            "load": load, "tracking": states.count("tracking"), "lost": states.count("lost"),
            **_accuracy(ts, gt, poses, ok)}


def main() -> None:
    from bimloc_addon import threads
    from bimloc_addon.transforms import make_pose, rotvec_to_matrix

    bim_map, n_faces, n_elements = _office_map(SWITCHES)
    ts, gt, scans = _scans(SWITCHES, n_scans=N_SCANS)
    T0 = gt[0] @ make_pose(rotvec_to_matrix([0.0, 0.0, np.deg2rad(2.0)]), [0.15, -0.13, 0.0])
    one = _run(bim_map, ts, gt, scans, T0)
    with mock.patch.object(threads, "_controller", lambda: None):
        default = _run(bim_map, ts, gt, scans, T0)
    blas = os.environ.get("OPENBLAS_NUM_THREADS", f"unset ({os.cpu_count()} cores)")
    rows = []
    as_set = f"BLAS threads as set (OPENBLAS_NUM_THREADS {blas})"
    for label, r in (("one BLAS thread (default)", one), (as_set, default)):
        rows.append(f"| {label} | {r['cpu_ms_median']:.1f} / {r['cpu_ms_p95']:.1f} | "
                    f"{r['wall_ms_median']:.1f} / {r['wall_ms_p95']:.1f} | {r['load']:.1f} | "
                    f"{r['ate_trans_rmse_m']:.4f} | {r['ate_rot_rmse_deg']:.3f} | "
                    f"{r['tracking']} / {r['lost']} |")
    markdown = (f"Office storey ({n_faces} triangles, {n_elements} elements), first {len(scans)} scans, "
                f"{np.mean([len(s.points) for s in scans]):.0f} points each.\n\n"
                "| BLAS in Tracker.step | CPU ms per scan median / p95 | wall ms median / p95 | load | "
                "ATE trans RMSE m | ATE rot RMSE ° | tracking / lost |\n|---|---|---|---|---|---|---|\n"
                + "\n".join(rows))
    write_section("lidar_threads", "LiDAR tracking: one BLAS thread per scan", markdown,
                  {"one_blas_thread": one, "blas_default": default, "n_scans": len(scans)})
    print(markdown)


if __name__ == "__main__":
    main()
