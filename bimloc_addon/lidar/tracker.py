"""Tracking a sequence of scans in the BIM map: prediction, deskewing, ICP, loss detection, recovery.

Per scan: predict the pose (constant velocity, or the relative motion of an odometry/IMU prior),
subsample the scan (voxel grid, then a random cap), deskew it with the predicted motion when it carries
per-point times, pick the storey map by the sensor's height, and register it (``icp.register``). A scan
whose fitness or RMSE fails the thresholds, or that follows a gap in the stream, is a loss: the pose is
searched around the prediction (a grid of positions and headings scored on a few hundred points, the
best few refined by ICP), then by global registration (FPFH + RANSAC); the scan is then ``recovered``,
or ``lost`` and left out of the trajectory.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import ConvergenceError
from ..progress import CancelFn, ProgressFn, check_cancel, no_progress
from ..transforms import invert, make_pose, matrix_to_rotvec, rotvec_to_matrix
from .icp import IcpConfig, IcpResult, register
from .map import BimMap

TRACKING, RECOVERED, LOST = "tracking", "recovered", "lost"


@dataclass
class TrackerConfig:
    voxel_m: float = 0.3  # subsampling grid
    max_points: int = 1500  # random cap after the grid
    icp: IcpConfig = field(default_factory=IcpConfig)
    min_fitness: float = 0.6  # below: lost (tracking in the test scenes: 0.9; clutter lowers it)
    max_rmse_m: float = 0.06  # above: lost
    gap_s: float = 0.5  # a larger gap between scans is a loss (the sensor moved unseen)
    max_speed_m_s: float = 2.0  # bounds the recovery search after a gap
    recovery_step_m: float = 0.5
    recovery_yaw_step_deg: float = 15.0
    recovery_min_radius_m: float = 1.0
    deskew: bool = True
    deskew_iterations: int = 2  # re-deskew with the registered pose's motion, then re-register
    seed: int = 0


@dataclass
class ScanReport:
    index: int
    timestamp: float
    source: str
    state: str  # tracking | recovered | lost
    fitness: float
    rmse_m: float
    time_ms: float
    n_points: int  # points in the scan (finite)
    n_used: int  # after subsampling
    iterations: int
    condition: float
    degenerate: list[str]
    storey: str | None
    gap_s: float | None = None
    recovery: str | None = None  # how a loss was resolved: 'search' | 'global'

    def to_dict(self) -> dict:
        d = asdict(self)
        d["rmse_m"] = None if not np.isfinite(self.rmse_m) else self.rmse_m
        return d


def subsample(points: np.ndarray, voxel_m: float, max_points: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of one point per occupied voxel, then at most ``max_points`` at random. Large scans are
    thinned at random to 4 x ``max_points`` first (the grid keeps the spatial spread; it costs a sort)."""
    cand = np.arange(len(points))
    if len(points) > 4 * max_points:
        cand = np.unique(rng.integers(0, len(points), 4 * max_points))
    keys = np.floor(points[cand] / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    if len(first) > max_points:
        first = rng.choice(first, max_points, replace=False)
    return cand[np.sort(first)]


def deskew(points: np.ndarray, times: np.ndarray, motion: np.ndarray, dt: float) -> np.ndarray:
    """Move points measured at their own times into the frame at time 0, given the motion ``motion``
    (4x4, the sensor's pose at ``dt`` in its pose at 0) assumed constant over the sweep."""
    from scipy.spatial.transform import Rotation

    if dt <= 0:
        return points
    omega = matrix_to_rotvec(motion[:3, :3]) / dt
    v = motion[:3, 3] / dt
    R = Rotation.from_rotvec(times[:, None] * omega[None, :])
    return R.apply(points) + times[:, None] * v[None, :]


def scale_motion(D: np.ndarray, a: float) -> np.ndarray:
    """The relative motion ``D`` scaled to a fraction ``a`` of its duration (constant twist approx.)."""
    return make_pose(rotvec_to_matrix(a * matrix_to_rotvec(D[:3, :3])), a * D[:3, 3])


class Tracker:
    """Localize scans one by one; ``step(scan)`` returns the ScanReport and the pose (None when lost)."""

    def __init__(self, bim_map: BimMap, T_init: np.ndarray, config: TrackerConfig | None = None,
                 odometry=None):
        self.map = bim_map
        self.cfg = config or TrackerConfig()
        self.odometry = odometry  # Trajectory of relative motion (sensor frame), or None
        self.rng = np.random.default_rng(self.cfg.seed)
        self.T_init = np.asarray(T_init, dtype=np.float64)
        self.last: tuple[float, np.ndarray] | None = None  # (t, T) of the last localized scan
        self.prev: tuple[float, np.ndarray] | None = None  # the one before
        self.index = 0

    # --- prediction -----------------------------------------------------------------------------
    def _relative_motion(self, t: float) -> np.ndarray | None:
        """Predicted motion from the last localized scan to time ``t`` (in the last scan's frame)."""
        if self.last is None:
            return None
        t1, T1 = self.last
        if self.odometry is not None:
            o1, _ = self.odometry.pose_at(t1)
            o2, _ = self.odometry.pose_at(t)
            if o1 is not None and o2 is not None:
                return invert(o1) @ o2
        if self.prev is None:
            return np.eye(4)
        t0, T0 = self.prev
        return scale_motion(invert(T0) @ T1, (t - t1) / (t1 - t0))

    def predict(self, t: float) -> np.ndarray:
        if self.last is None:
            return self.T_init.copy()
        D = self._relative_motion(t)
        return self.last[1] @ D

    # --- one scan ---------------------------------------------------------------------------------
    def step(self, scan) -> tuple[ScanReport, np.ndarray | None]:
        t_start = time.perf_counter()
        cfg = self.cfg
        gap = None if self.last is None else scan.timestamp - self.last[0]
        T_pred = self.predict(scan.timestamp)
        sel = subsample(scan.points, cfg.voxel_m, cfg.max_points, self.rng)
        raw = pts = scan.points[sel]
        span = float(np.ptp(scan.times)) if scan.times is not None else 0.0
        skewed = cfg.deskew and span > 0 and gap is not None and 0 < gap <= cfg.gap_s
        if skewed:
            D = scale_motion(self._relative_motion(scan.timestamp), span / gap)
            pts = deskew(raw, scan.times[sel], D, span)
        storey = self.map.storey_at(T_pred[2, 3])
        mp, mn, _, tree = self.map.submap(storey)
        first = self.last is None
        res = register(pts, T_pred, tree, mp, mn, cfg.icp,
                       corr_start_m=2.0 * cfg.icp.corr_start_m if first else None)
        for _ in range(cfg.deskew_iterations if skewed else 0):
            # the sweep's motion from the registered pose, not only the prediction (the velocity of
            # two noisy poses alone makes the deskew, and so the next pose, oscillate)
            D = scale_motion(invert(self.last[1]) @ res.T, span / gap)
            pts = deskew(raw, scan.times[sel], D, span)
            res = register(pts, res.T, tree, mp, mn, cfg.icp, corr_start_m=cfg.icp.corr_end_m)
        state, how = TRACKING, None
        lost_gap = gap is not None and gap > cfg.gap_s
        radius = max(cfg.recovery_min_radius_m, cfg.max_speed_m_s * (gap or 0.0))
        reach = radius + 0.5  # no result may move farther than this from the prediction

        def good(r):
            return r is not None and self._good(r) and np.linalg.norm(r.T[:3, 3] - T_pred[:3, 3]) <= reach

        if lost_gap or first or not good(res):
            how = "prediction" if good(res) else None
            cand = self._search(pts, T_pred, radius, tree, mp, mn)
            if good(cand) and (not good(res) or cand.fitness > res.fitness + 0.02):
                res, how = cand, "search"
            if not good(res):
                cand = self._global(pts, T_pred, radius, mp, mn, tree)
                if good(cand):
                    res, how = cand, "global"
            if not good(res):
                state = LOST
            elif not first:
                state = RECOVERED
        report = ScanReport(self.index, scan.timestamp, scan.source, state, res.fitness, res.rmse_m,
                            1e3 * (time.perf_counter() - t_start), len(scan.points), len(pts),
                            res.iterations, res.condition, res.degenerate, storey,
                            gap_s=gap if lost_gap else None, recovery=how)
        self.index += 1
        if state == LOST:
            return report, None
        if self.last is not None and not lost_gap:
            self.prev = self.last
        else:
            self.prev = None
        self.last = (scan.timestamp, res.T)
        return report, res.T

    def _good(self, res: IcpResult) -> bool:
        return res.fitness >= self.cfg.min_fitness and res.rmse_m <= self.cfg.max_rmse_m

    # --- recovery ---------------------------------------------------------------------------------
    def _search(self, pts, T_pred, radius, tree, mp, mn):
        """Positions within ``radius`` (horizontal grid) and headings about the prediction."""
        step = self.cfg.recovery_step_m
        k = int(np.ceil(radius / step))
        offs = np.array([(i * step, j * step, 0.0) for i in range(-k, k + 1) for j in range(-k, k + 1)
                         if (i * i + j * j) * step * step <= radius * radius + 1e-9])
        yaws = np.deg2rad(np.arange(0.0, 360.0, self.cfg.recovery_yaw_step_deg))
        return search_poses(pts, T_pred[:3, 3] + offs, T_pred[:3, :3], yaws, tree, mp, mn, self.cfg,
                            self.rng, prefer=T_pred[:3, 3])

    def _global(self, pts, T_pred, radius, mp, mn, tree):
        """FPFH + RANSAC against the map within ``radius`` + 15 m of the prediction, refined by ICP (the
        caller keeps it only near the prediction: a building repeats itself, and a far-away match is more
        likely a look-alike room than the sensor's position)."""
        from ..align import global_registration

        near = np.linalg.norm(mp[:, :2] - T_pred[:2, 3], axis=1) < radius + 15.0
        try:
            g = global_registration(pts, mp[near], voxel_m=max(self.cfg.voxel_m, 0.2),
                                    target_normals=mn[near], seed=self.cfg.seed, max_iterations=20_000)
        except ConvergenceError:
            return None
        return register(pts, g.matrix, tree, mp, mn, self.cfg.icp, corr_start_m=0.5)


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


def track(bim_map: BimMap, scans, T_init: np.ndarray, config: TrackerConfig | None = None, odometry=None,
          on_scan=None, progress: ProgressFn = no_progress, cancelled: CancelFn | None = None,
          total: int = 0):
    """Track an iterable of scans. Returns (reports, timestamps, poses) of the localized scans.
    ``on_scan(scan, report, T)`` is called after each scan (T None when lost)."""
    tracker = Tracker(bim_map, T_init, config, odometry)
    reports, stamps, poses = [], [], []
    for k, scan in enumerate(scans):
        check_cancel(cancelled)
        report, T = tracker.step(scan)
        reports.append(report)
        if T is not None:
            stamps.append(scan.timestamp)
            poses.append(T)
        if on_scan is not None:
            on_scan(scan, report, T)
        progress(k + 1, total, f"scan {k + 1}: {report.state}, fitness {report.fitness:.2f}")
    return reports, np.array(stamps), np.array(poses).reshape(-1, 4, 4)
