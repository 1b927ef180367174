"""The first scan's sensor pose without a prior (global initialisation of ``localize-lidar``): an
exhaustive search of headings and positions over each storey's floor levels, scored by the share of
scan points landing on map faces that look at the sensor, refined by ICP; global registration (FPFH +
RANSAC) when that finds nothing.

Frames: poses sensor-to-world in the BIM frame (metres, Z up); scans in the sensor frame.
"""

from __future__ import annotations

import numpy as np

from ..errors import ConvergenceError
from ..transforms import make_pose, rotvec_to_matrix
from .icp import IcpResult, register
from .map import BimMap
from .tracker import TrackerConfig, subsample


def search_poses(pts, positions, R_base, yaws, tree, mp, mn, cfg: TrackerConfig, rng, prefer=None,
                 n_score: int = 200, n_refine: int = 6) -> IcpResult | None:
    """Score every (heading, position) candidate by the share of ``n_score`` scan points that land on a
    map face looking at the sensor (within 0.15 m), then refine the best ``n_refine`` by ICP; the best
    refined result (ties go to candidates near ``prefer``)."""
    sub = pts[rng.choice(len(pts), min(n_score, len(pts)), replace=False)]
    scale = np.ptp(positions[:, :2], axis=0).max() if len(positions) > 1 else 1.0
    scored = []
    for yaw in yaws:
        R = rotvec_to_matrix([0.0, 0.0, yaw]) @ R_base
        rotated = sub @ R.T
        cand = (positions[:, None, :] + rotated[None, :, :]).reshape(-1, 3)
        d, idx = tree.query(cand, k=1, distance_upper_bound=0.2)
        ok = np.nonzero(np.isfinite(d))[0]
        q, nn = mp[idx[ok]], mn[idx[ok]]
        sensor = np.repeat(positions, len(sub), axis=0)[ok]
        good = np.zeros(len(cand), dtype=bool)
        good[ok] = (np.einsum("ij,ij->i", nn, sensor - q) > 0) & (
            np.abs(np.einsum("ij,ij->i", nn, cand[ok] - q)) < 0.15)
        fit = good.reshape(len(positions), len(sub)).mean(axis=1)
        if prefer is not None:  # tie-break towards the prediction
            fit = fit - 0.02 * np.linalg.norm(positions[:, :2] - prefer[:2], axis=1) / max(scale, 1e-9)
        for i in np.argsort(-fit)[:n_refine]:
            scored.append((fit[i], positions[i], R))
    scored.sort(key=lambda c: -c[0])
    best = None
    margin = 0.02 if prefer is not None else 0.0  # a later (farther) candidate must be clearly better
    for _, p, R in scored[:n_refine]:
        res = register(pts, make_pose(R, p), tree, mp, mn, cfg.icp, corr_start_m=0.5)
        if best is None or res.fitness > best.fitness + margin:
            best = res
    return best


def floor_levels(points: np.ndarray, normals: np.ndarray, bin_m: float = 0.1, min_share: float = 0.05):
    """Heights (m) of the map's upward-facing surfaces that hold at least ``min_share`` of them."""
    up = points[normals[:, 2] > 0.9, 2]
    if not len(up):
        return np.array([float(np.min(points[:, 2]))])
    hist, edges = np.histogram(up, bins=max(1, int(np.ptp(up) / bin_m) + 1))
    peaks = np.nonzero(hist >= min_share * len(up))[0]
    return 0.5 * (edges[peaks] + edges[peaks + 1])


def _wall_angle_deg(normals: np.ndarray, weights=None) -> tuple[float, float]:
    """Dominant wall direction modulo 90 deg of (near-)horizontal normals, and the share of normals
    within 5 deg of it (how Manhattan the geometry is)."""
    h = normals[np.abs(normals[:, 2]) < 0.3]
    if len(h) < 20:
        return 0.0, 0.0
    a = np.degrees(np.arctan2(h[:, 1], h[:, 0])) % 90.0
    hist, _ = np.histogram(a, bins=90, range=(0.0, 90.0))
    smooth = hist + np.roll(hist, 1) + np.roll(hist, -1)
    peak = int(np.argmax(smooth))
    near = np.abs((a - peak - 0.5 + 45.0) % 90.0 - 45.0) < 5.0
    mean = peak + 0.5 + float(np.mean((a[near] - peak - 0.5 + 45.0) % 90.0 - 45.0)) if near.any() else peak
    return float(mean), float(near.mean())


def candidate_yaws(pts: np.ndarray, map_normals: np.ndarray, step_deg: float) -> np.ndarray:
    """Headings to try for a level sensor: where both the scan and the map have a dominant wall
    direction (a Manhattan building), the four that align them; else every ``step_deg``."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(12))
    scan_deg, scan_share = _wall_angle_deg(np.asarray(pc.normals))
    map_deg, map_share = _wall_angle_deg(map_normals)
    if min(scan_share, map_share) < 0.5:
        return np.deg2rad(np.arange(0.0, 360.0, step_deg))
    return np.deg2rad(map_deg - scan_deg + np.arange(4) * 90.0)


def initial_pose_global(bim_map: BimMap, scan, config: TrackerConfig | None = None,
                        step_m: float = 0.25, tries: int = 2) -> np.ndarray:
    """Sensor pose of the first scan without a prior. First an exhaustive search: positions on a
    ``step_m`` grid over the map's footprint at each floor level plus the sensor's height over the floor
    (the lowest scan points; the sensor is assumed roughly level), the four headings that align the
    dominant wall directions of scan and map (every 15 deg in a non-Manhattan building), scored and
    refined as in recovery. Then, if that finds nothing, global registration (FPFH + RANSAC, align.py),
    which single VLP-16 scans of a corridor often mislead (few distinctive features). Raises
    ConvergenceError when no pose scores as tracking."""
    from ..align import global_registration

    cfg = config or TrackerConfig()
    rng = np.random.default_rng(cfg.seed)
    pts = scan.points[subsample(scan.points, cfg.voxel_m, cfg.max_points, rng)]
    height = -float(np.percentile(scan.points[:, 2], 1.0))
    good = lambda r: r is not None and r.fitness >= cfg.min_fitness and r.rmse_m <= cfg.max_rmse_m  # noqa: E731
    best = None
    for storey in [b[0] for b in bim_map.storey_bands()] or [None]:
        mp, mn, _, tree = bim_map.submap(storey)
        lo, hi = mp[:, :2].min(axis=0), mp[:, :2].max(axis=0)
        gx, gy = np.meshgrid(np.arange(lo[0], hi[0], step_m), np.arange(lo[1], hi[1], step_m))
        yaws = candidate_yaws(pts, mn, cfg.recovery_yaw_step_deg)
        for z in floor_levels(mp, mn):
            if z + height >= mp[:, 2].max():
                continue  # the top of a roof slab, not a floor under the sensor
            positions = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z + height)])
            res = search_poses(pts, positions, np.eye(3), yaws, tree, mp, mn, cfg, rng, n_score=100)
            if res is not None and (best is None or res.fitness > best.fitness):
                best = res
    if good(best):
        return best.T
    for storey in [b[0] for b in bim_map.storey_bands()] or [None]:
        mp, mn, _, tree = bim_map.submap(storey)
        for seed in range(tries):
            try:
                g = global_registration(pts, mp, voxel_m=max(cfg.voxel_m, 0.3), target_normals=mn,
                                        seed=cfg.seed + seed)
            except ConvergenceError:
                continue
            res = register(pts, g.matrix, tree, mp, mn, cfg.icp, corr_start_m=0.5)
            if best is None or res.fitness > best.fitness:
                best = res
    if good(best):
        return best.T
    fit = 0.0 if best is None else best.fitness
    raise ConvergenceError(f"{scan.source}: global registration of the first scan found no pose "
                           f"(best fitness {fit:.2f} < {cfg.min_fitness}); give --init INIT.txt")
