"""Alignment to the BIM on the synthetic corridor building (2 storeys, 6 rooms per side, stair hall).

- Point pairs: 3-6 picks at BIM vertices, 2 cm Gaussian noise per axis on the cloud picks; error of the
  recovered transform (translation at the picks' centroid, rotation) and after ICP from it.
- ICP from 0.5 m / 5 degrees: a partial scan (map points within 8 m of a corridor point, resampled with
  another seed, 1 cm noise) offset by exactly 0.5 m along a random direction and 5 degrees about a random
  axis; goal < 1 cm and < 0.1 degrees.
- Global alignment without picks: bench_align_global.py (the FPFH + RANSAC trials, 0 of 4 at 82-151 s each,
  are no longer run).
- ICP wall time for a 1 M-point cloud against the map (voxel levels included).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import write_section
from bimloc_addon import align
from bimloc_addon.bim.model import load_model
from bimloc_addon.synth.building import corridor_building
from bimloc_addon.synth.ifc_write import write_ifc
from bimloc_addon.transforms import make_pose, rotation_angle, rotvec_to_matrix

RNG = np.random.default_rng(2026)


def corridor_map():
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.ifc"
        write_ifc(corridor_building(6, open_door=2), path, seed_name="bench-align")
        v, f, _ = load_model(path).combined()
    pts, nrm = align.sample_mesh(v, f, spacing_m=0.05, seed=1)
    return v, f, pts, nrm


def random_rotation(angle_deg: float) -> np.ndarray:
    axis = RNG.normal(size=3)
    return rotvec_to_matrix(axis / np.linalg.norm(axis) * np.radians(angle_deg))


def errors(T_true, T_est, at):
    E = np.linalg.inv(T_true) @ T_est
    d = align.transform_points(T_est, at) - align.transform_points(T_true, at)
    R = E[:3, :3] / np.cbrt(np.linalg.det(E[:3, :3]))
    return float(np.linalg.norm(d)), float(np.degrees(rotation_angle(R)))


def partial_scan(pool, centre, radius=8.0, n=60_000, noise=0.01):
    """Points of ``pool`` (the model sampled with another seed than the map) near ``centre``, noisy."""
    near = pool[np.linalg.norm(pool - centre, axis=1) < radius]
    near = near[RNG.choice(len(near), min(n, len(near)), replace=False)]
    return near + RNG.normal(scale=noise, size=near.shape)


def stats(a):
    a = np.asarray(a)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def main():
    t0 = time.perf_counter()
    v, f, pts, nrm = corridor_map()
    pool, _ = align.sample_mesh(v, f, spacing_m=0.05, seed=7)
    bim_map = align.MapLevels(pts, nrm)  # downsampled once per ICP level, reused by every alignment
    corridor_centres = np.array([[x, 5.0, 1.5] for x in np.linspace(3, 22, 8)])
    data = {"map_points": len(pts), "map_triangles": len(f)}
    rows = []

    # Point pairs + ICP
    verts = np.unique(np.round(v, 3), axis=0)
    pair_rows = {}
    for n in (3, 4, 5, 6):
        tr, rot, tr_icp, rot_icp, warned = [], [], [], [], []
        for trial in range(8):
            centre = corridor_centres[trial % len(corridor_centres)]
            cand = verts[np.linalg.norm(verts - centre, axis=1) < 7.0]
            picks = cand[RNG.choice(len(cand), n, replace=False)]
            T_true = make_pose(random_rotation(RNG.uniform(0, 180)), RNG.uniform(-20, 20, 3))
            src = align.transform_points(np.linalg.inv(T_true), picks) + RNG.normal(scale=0.02, size=(n, 3))
            try:
                res = align.solve_pairs(src, picks)
            except Exception:  # a random draw of collinear picks: skipped, counted
                continue
            scan = align.transform_points(np.linalg.inv(T_true), partial_scan(pool, centre))
            e = errors(T_true, res.matrix, src.mean(axis=0))
            warned.append(bool(res.warnings))
            tr.append(e[0])
            rot.append(e[1])
            refined = align.icp(scan, bim_map, init=res.matrix)
            e = errors(T_true, refined.matrix, align.transform_points(np.linalg.inv(T_true), centre[None])[0])
            tr_icp.append(e[0])
            rot_icp.append(e[1])
        quiet = [r for r, w in zip(rot, warned, strict=True) if not w]
        pair_rows[n] = {"trials": len(tr), "pairs_trans_m": stats(tr), "pairs_rot_deg": stats(rot),
                        "icp_trans_m": stats(tr_icp), "icp_rot_deg": stats(rot_icp),
                        "warned": int(sum(warned)),
                        "max_rot_deg_unwarned": float(max(quiet)) if quiet else None,
                        "warned_rot_deg": [float(r) for r, w in zip(rot, warned, strict=True) if w]}
        rows.append(f"| {n} pairs, 2 cm noise ({len(tr)} trials) | {np.median(tr) * 100:.2f} / "
                    f"{np.max(tr) * 100:.2f} cm | {np.median(rot):.3f} / {np.max(rot):.3f}° | "
                    f"{np.median(tr_icp) * 100:.2f} / {np.max(tr_icp) * 100:.2f} cm | "
                    f"{np.median(rot_icp):.3f} / {np.max(rot_icp):.3f}° | {sum(warned)} "
                    f"({'max ' + format(max(quiet), '.2f') + '° unwarned' if quiet else 'all'}) |")
    data["pairs"] = pair_rows

    # ICP from 0.5 m / 5 degrees
    tr, rot, times, fits = [], [], [], []
    for trial in range(12):
        centre = corridor_centres[trial % len(corridor_centres)]
        scan = partial_scan(pool, centre)
        d = RNG.normal(size=3)
        offset = make_pose(random_rotation(5.0), 0.5 * d / np.linalg.norm(d))
        # The scan is in the BIM frame moved by ``offset``: ICP must find offset^-1.
        moved = align.transform_points(offset, scan)
        t1 = time.perf_counter()
        res = align.icp(moved, bim_map)
        times.append(time.perf_counter() - t1)
        e = errors(np.linalg.inv(offset), res.matrix, align.transform_points(offset, centre[None])[0])
        tr.append(e[0])
        rot.append(e[1])
        fits.append(res.fitness)
    ok = [(a < 0.01 and b < 0.1) for a, b in zip(tr, rot, strict=True)]
    data["icp_05m_5deg"] = {"trials": len(tr), "trans_m": stats(tr), "rot_deg": stats(rot),
                            "time_s": stats(times), "fitness": stats(fits),
                            "success_rate": float(np.mean(ok))}
    rows.append(f"| ICP from 0.5 m / 5° ({len(tr)} trials, ~60 k-point scans) | — | — | "
                f"{np.median(tr) * 100:.2f} / {np.max(tr) * 100:.2f} cm | "
                f"{np.median(rot):.3f} / {np.max(rot):.3f}° | — |")
    data["icp_05m_5deg"]["successes"] = int(sum(ok))

    # ICP time for a 1 M-point cloud
    big, _ = align.sample_mesh(v, f, spacing_m=0.05 * np.sqrt(len(pts) / 1_000_000), seed=9)
    big = big[RNG.choice(len(big), 1_000_000, replace=len(big) < 1_000_000)] + RNG.normal(scale=0.01,
                                                                                          size=(1_000_000, 3))
    offset = make_pose(random_rotation(5.0), [0.3, 0.4, 0.0])
    moved = align.transform_points(offset, big)
    t1 = time.perf_counter()
    fresh = align.MapLevels(pts, nrm)
    for voxel in align.DEFAULT_VOXELS_M:
        fresh.level(voxel)
    t_prep = time.perf_counter() - t1
    t1 = time.perf_counter()
    res = align.icp(moved, fresh)
    t_big = time.perf_counter() - t1
    e = errors(np.linalg.inv(offset), res.matrix, np.array([12.0, 5.0, 1.5]))
    data["icp_1M"] = {"points": 1_000_000, "time_s": t_big, "map_levels_s": t_prep, "trans_m": e[0],
                      "rot_deg": e[1], "map_points": len(pts)}
    data["total_s"] = time.perf_counter() - t0

    icp = data["icp_05m_5deg"]
    table = "\n".join([
        f"Map: corridor building IFC sampled every 5 cm ({len(pts):,} points with normals). ICP voxels "
        f"{align.DEFAULT_VOXELS_M} m, Tukey kernel. Figures are median / max.",
        "",
        "| case | pairs: translation | pairs: rotation | after ICP: translation | after ICP: rotation "
        "| warned: poor rotation constraint |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        "- Pair warnings (`align.rotation_warnings`, before any ICP): the picks' linearised rotation "
        "uncertainty for 2 cm picking error over 0.5°.",
        f"- ICP from 0.5 m / 5°: {icp['successes']} of {icp['trials']} trials under 1 cm and 0.1°; "
        f"median {icp['time_s']['median']:.2f} s per alignment; "
        f"fitness median {icp['fitness']['median']:.3f}.",
        "- Map levels keep one original point per voxel and normal direction (both faces of a wall stay "
        "apart); global alignment without picks: see the next section.",
        f"- ICP of a 1,000,000-point cloud against the map (0.5 m / 5° start): {t_big:.2f} s (voxel levels "
        f"of the cloud included; the map's levels, built once per map, took {t_prep:.2f} s); "
        f"error {e[0] * 100:.2f} cm, {e[1]:.3f}°.",
    ])
    write_section("align", "Alignment to the BIM (point pairs, ICP, global registration)", table, data)
    print(table)
    cloud_display()



def cloud_display():
    """Importing a 10 M-point cloud into Blender: read, decimate to the display budget, build the points
    object; and the geometry-nodes evaluation of the displayed points (what a viewport redraw re-uses)."""
    import bpy

    from bimloc_addon.blender_bridge import blender_layer
    from bimloc_addon.formats.clouds import PointCloud, read_cloud, write_cloud

    layer = blender_layer()
    n = 10_000_000
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "big.ply"
        pts = RNG.uniform(0, 50, (n, 3))
        write_cloud(path, PointCloud(pts, RNG.uniform(0, 1, (n, 3))))
        del pts
        t0 = time.perf_counter()
        read_cloud(path)
        t_read = time.perf_counter() - t0
        rows, data = [], {"points": n, "read_s": t_read}
        for budget in (1_000_000, 2_000_000):
            t0 = time.perf_counter()
            obj = layer.operators.import_cloud.import_cloud(bpy.context.scene, path,
                                                            max_display_points=budget)
            t_import = time.perf_counter() - t0
            t0 = time.perf_counter()
            geo = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).evaluated_geometry()
            shown = len(geo.pointcloud.points)
            t_eval = time.perf_counter() - t0
            data[f"budget_{budget}"] = {"import_s": t_import, "points_shown": shown, "evaluate_s": t_eval,
                                        "mesh_mb_in_blend": shown * 16 / 1e6}  # float32 xyz + byte RGBA
            rows.append(f"| {n:,} | {shown:,} | {t_import:.1f} s | {t_eval:.2f} s |")
            mesh = obj.data
            bpy.data.objects.remove(obj)
            bpy.data.meshes.remove(mesh)
    table = "\n".join([
        "A 10 M-point coloured PLY (float64) imported with `bimloc.import_cloud`: the full cloud stays in "
        f"its file (read alone: {t_read:.1f} s); a random subset is shown as points (mesh vertices + colour "
        "attribute, Mesh-to-Points geometry nodes). The viewport draws only the shown points; the evaluation "
        "time is the geometry-nodes pass Blender re-uses for every redraw.",
        "",
        "| cloud points | shown | import (read + decimate + build) | points evaluation |",
        "|---|---|---|---|",
        *rows,
    ])
    write_section("cloud_display", "Point clouds in Blender (10 M points)", table, data)
    print(table)


if __name__ == "__main__":
    main()
