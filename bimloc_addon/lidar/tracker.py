"""Tracking a sequence of scans in the BIM map: prediction, deskewing, ICP, evidence, recovery.

Per scan: subsample the scan (voxel grid, then a random cap), deskew it with the predicted motion when it
carries per-point times, register it on the previous scan (``odometry.ScanOdometry``: scan-to-scan ICP,
its unconstrained directions kept at the constant-velocity guess) and predict the pose: the heading
from that motion (its information scaled down by ``odo_info_scale`` and floored), the position from the
poses' constant velocity where it agrees with the odometry's within ``cv_odo_agree_m`` (else the
odometry's), height, roll and pitch the last pose's, with the random-walk noise; without odometry, or with
an odometry/IMU prior given, constant velocity or the prior. Pick the storey map by the sensor's height
and register the scan (``icp.register``) with the prediction as a prior, from an odometry prediction
with a narrow radius and kernel from the start (``narrow_*``: a wall moved 0.2 m, clutter next to a wall,
never pulls): directions the geometry does not constrain keep the prediction and its growing uncertainty
(REPORT.json: ``constrained_by``).

No silent drift: the map poses are checked against the odometry chain since an anchor (the last pose
that agreed, ``chain_*``, horizontal position and heading); a map pose that disagrees beyond the
tolerance (and 3 sigma of the chain) is reported ``degraded`` with the disagreement, never ``tracking``.

A registration is judged by its evidence, not by whole-scan fitness (real maps lack floors, furniture,
people): enough scan points matched on BIM surfaces (``min_matched``), a small inlier RMSE, a pose
consistent with the prediction, and the information the scan gave (the data Hessian's eigenvalues).
State per scan: ``tracking`` (every direction constrained, position sigma <= ``tracking_sigma_m``),
``degraded`` (some direction held by the prediction, or the evidence is thin: the pose is the best
estimate but not vouched for), ``recovered`` (found again by the search after a loss or a gap), ``lost``
(left out of the trajectory). A loss is searched by 2-D plan correlation (``recovery.plan_search``)
around the prediction, the best few candidates refined by ICP. After a gap (or a loss the odometry
cannot bridge) every distinct candidate is carried by the odometry over the next scans and registered
again (``recovery.Verifier``): the scans stay ``lost`` until one candidate is clearly the pose (a
look-alike room, a point-symmetric building turned round in the gap: lost rather than a wrong pose).

Surfaces the scans keep seeing but the map lacks (floor, ceiling) join the tracker's map as planes
marked not-in-BIM (``surfaces.SurfaceLearner``); they are reported, never written into the BIM map.
The first pose without a prior comes from ``initial_pose.initial_pose_global``.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from ..progress import CancelFn, ProgressFn, check_cancel, no_progress
from ..threads import with_one_blas_thread
from ..transforms import invert, make_pose, matrix_to_rotvec, rotation_error_rad, rotvec_to_matrix
from .icp import AXES, IcpConfig, IcpResult, pose_delta, register
from .map import BimMap
from .odometry import OdometryConfig, ScanOdometry, narrow
from .recovery import PlanField, RecoveryConfig, Verifier, VerifyConfig, _wrap, level_rotation, plan_search
from .surfaces import SurfaceConfig, SurfaceLearner

TRACKING, DEGRADED, RECOVERED, LOST = "tracking", "degraded", "recovered", "lost"


@dataclass
class TrackerConfig:
    voxel_m: float = 0.3  # subsampling grid
    max_points: int = 1500  # random cap after the grid
    min_points: int = 600  # fewer after the grid: subsample again on half the grid
    icp: IcpConfig = field(default_factory=IcpConfig)
    min_matched: int = 60  # scan points with an inlier on a BIM surface, at least
    min_matched_share: float = 0.1  # ... and this share of the used points
    min_fitness: float = 0.6  # global initialisation only (the first scan has no prediction)
    max_rmse_m: float = 0.06  # inlier RMSE above: not a registration
    gap_s: float = 0.5  # a larger gap between scans is a loss (the sensor moved unseen)
    max_speed_m_s: float = 2.0  # bounds the recovery search after a gap
    recovery_min_radius_m: float = 1.0
    recovery_max_radius_m: float = 8.0
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    recovery_step_m: float = 0.5  # global initialisation grid
    recovery_yaw_step_deg: float = 15.0
    # prediction noise (random walk of the constant-velocity model, per second): a person walking
    sigma_trans_m_s: float = 0.5  # m / sqrt(s): weak, so that it only decides what the scan leaves open
    sigma_rot_deg_s: float = 15.0  # deg / sqrt(s), heading
    sigma_tilt_deg_s: float = 5.0  # roll and pitch: a carried sensor stays about level
    sigma_z_m_s: float = 0.1  # height: a carried sensor stays at about its height over the floor
    odometry_noise: float = 0.2  # factor on the two above with an odometry prior
    tracking_sigma_m: float = 0.025  # position sigma (largest axis) above: degraded (the sigma is
    # optimistic where the map is thin, neighbouring residuals are correlated: 0.025 m kept every
    # tracked scan within 0.1 m on the sequences measured)
    tracking_sigma_deg: float = 1.0
    lost_sigma_m: float = 1.0  # above: lost (the prediction has nothing left to say)
    min_share_drop: float = 0.5  # a scan matching under this part of the recent share is searched again
    recovery_share: float = 0.8  # a search result matches this part of the recent tracked scans' share
    max_innovation: float = 25.0  # Mahalanobis^2 of the registered pose from the prediction above: a jump
    learn_surfaces: bool = True
    surfaces: SurfaceConfig = field(default_factory=SurfaceConfig)
    deskew: bool = True
    deskew_iterations: int = 2  # re-deskew with the registered pose's motion, then re-register
    # scan-to-scan odometry (``odometry.ScanOdometry``): the prediction when no odometry prior is given
    scan_odometry: bool = True
    odometry_cfg: OdometryConfig = field(default_factory=OdometryConfig)
    odo_floor_m: float = 0.005  # per-step noise added to the odometry's own covariance (optimistic: in a
    # small room of duplex.ifc its steps erred by 0.1-0.9 deg, its eigenvalues near the degenerate bound)
    odo_floor_deg: float = 0.1
    odo_info_scale: float = 0.1  # on the odometry's information: its steps err by more than it says,
    # and systematically along weak directions (a plain corridor: ~1 cm per 12 cm step, scan after scan)
    narrow_corr_m: float = 0.3  # map ICP from an odometry prediction: radius and kernel from the start
    narrow_tukey_m: float = 0.1
    cv_odo_agree_m: float = 0.05  # constant velocity and odometry positions this close: the prediction
    # consistency of map poses with the odometry chain since an anchor (a pose that agreed)
    chain_scans: int = 10  # the anchor moves on after this many consistent scans
    chain_tol_m: float = 0.05  # disagreement above tol + per_m x path: the map pose is suspect
    chain_tol_per_m: float = 0.02
    chain_tol_deg: float = 1.0
    chain_max_m: float = 10.0  # a disagreement that lasts this far: the anchor is dropped
    max_yaw_rate_deg_s: float = 90.0  # bounds the heading search after a gap
    # elements the tracking scans keep seeing off their planned surface (a moved wall): left out of the
    # tracker's map (still in the BIM map the deviations are measured on), so that no later registration
    # (a recovery's wide search above all) locks onto them
    suspect_residual_m: float = 0.1  # a paired point farther than this off the planned face is "off"
    suspect_share: float = 0.6  # ... a scan sees the element off when this share of its pairs is
    suspect_min_points: int = 20  # (pairs of one element in one scan, at least)
    suspect_min_scans: int = 5  # off in this many tracking scans, and in 80 % of those that saw it: left out
    verify: VerifyConfig = field(default_factory=VerifyConfig)
    seed: int = 0


@dataclass
class ScanReport:
    index: int
    timestamp: float
    source: str
    state: str  # tracking | degraded | recovered | lost
    fitness: float
    rmse_m: float
    time_ms: float
    n_points: int  # points in the scan (finite)
    n_used: int  # after subsampling
    iterations: int
    condition: float
    degenerate: list[str]  # directions the data left unconstrained (held by the prediction)
    storey: str | None
    gap_s: float | None = None
    recovery: str | None = None  # how a loss was resolved: 'search'
    n_matched: int = 0  # inliers on BIM surfaces
    n_not_in_bim: int = 0  # inliers on learned not-in-BIM surfaces
    constrained_by: dict = field(default_factory=dict)  # {'map': [axes], 'prediction': [axes]}
    min_eigenvalue: float = 0.0  # smallest eigenvalue of the data Hessian, equivalent points
    sigma_m: float = 0.0  # position sigma after the update (largest axis)
    sigma_deg: float = 0.0
    reason: str = ""  # why not tracking
    cpu_ms: float = 0.0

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


def _sigmas(P: np.ndarray) -> tuple[float, float]:
    """(largest position sigma m, largest rotation sigma deg) of a 6x6 covariance (rot rad, trans m)."""
    st = float(np.sqrt(max(np.linalg.eigvalsh(P[3:, 3:])[-1], 0.0)))
    sr = float(np.degrees(np.sqrt(max(np.linalg.eigvalsh(P[:3, :3])[-1], 0.0))))
    return st, sr


def held_by_prediction(res: IcpResult, info_pred: np.ndarray) -> list[str]:
    """Directions (named by the world axis nearest each eigenvector of the scan's information) along
    which the scan told less than the prediction already knew: there the pose is the prediction's."""
    if res.info is None:
        return list(AXES)
    S_inv = np.diag([1 / res.scale] * 3 + [1.0] * 3)
    prior = S_inv @ info_pred @ S_inv  # the 6-vector coordinates of the data information
    evals, evecs = np.linalg.eigh(res.info)
    held = [AXES[int(np.argmax(np.abs(u)))] for lam, u in zip(evals, evecs.T, strict=True)
            if lam < u @ prior @ u]
    return sorted(set(held), key=AXES.index)


class Tracker:
    """Localize scans one by one; ``step(scan)`` returns the ScanReport and the pose (None when lost)."""

    def __init__(self, bim_map: BimMap, T_init: np.ndarray, config: TrackerConfig | None = None,
                 odometry=None, sigma_init_m: float = 0.3, sigma_init_deg: float = 3.0):
        self.map = bim_map
        self.cfg = config or TrackerConfig()
        self.odometry = odometry  # Trajectory of relative motion (sensor frame), or None
        self.rng = np.random.default_rng(self.cfg.seed)
        self.T_init = np.asarray(T_init, dtype=np.float64)
        self.last: tuple[float, np.ndarray] | None = None  # (t, T) of the last localized scan
        self.prev: tuple[float, np.ndarray] | None = None  # the one before
        self.P = np.diag([np.deg2rad(sigma_init_deg) ** 2] * 3 + [sigma_init_m ** 2] * 3)
        self.index = 0
        self.fields: dict = {}
        self.look_alikes = 0  # distinct poses that matched as well as the chosen one in the last search
        self.shares: list[float] = []  # BIM-matched share of the last tracked scans
        self.surfaces = SurfaceLearner(self.cfg.surfaces, dict(bim_map.storey_elevations),
                                       {})
        use_odo = self.cfg.scan_odometry and odometry is None
        self.scan_odo = ScanOdometry(self.cfg.odometry_cfg) if use_odo else None
        self.seen_t: float | None = None  # the previous scan's time (any state)
        self.odo_last = None  # (motion, dt) of the last odometry step
        self.D_acc: np.ndarray | None = np.eye(4)  # motion from the last localized scan to the previous scan
        self.P_acc = np.zeros((6, 6))
        self.anchor = None  # (pose, odometry since, scans, path m): the chain the map poses are checked on
        self._next_anchor = None
        self.chain_bad = 0  # consecutive scans the map pose disagreed with the odometry chain
        self.lost_streak = 0
        self.verifier: Verifier | None = None
        self.watch: dict = {}  # element -> (tracking scans that paired it, scans that saw it off)
        self.suspects: dict = {}  # element -> label: left out of the tracker's map
        self._subs: dict = {}
        self.v_cov = self.P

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
        """The pose at ``t``. Without odometry, constant velocity in the horizontal position and the
        heading only: height, roll and pitch stay at the last pose's (a carried sensor bobs about a
        level pose; extrapolating the bob is drift where the scan does not constrain it, a small room
        with no floor in view)."""
        if self.last is None:
            return self.T_init.copy()
        T1 = self.last[1]
        T = T1 @ self._relative_motion(t)
        if self.odometry is None:
            T[2, 3] = T1[2, 3]
            heading = rotvec_to_matrix([0.0, 0.0, level_rotation(T[:3, :3])[1]])
            T[:3, :3] = heading @ level_rotation(T1[:3, :3])[0]
        return T

    def predicted_covariance(self, t: float) -> np.ndarray:
        if self.last is None:
            return self.P.copy()
        dt = max(t - self.last[0], 1e-3)
        k = self.cfg.odometry_noise if self.odometry is not None else 1.0
        c = self.cfg
        q = np.r_[[np.deg2rad(k * c.sigma_tilt_deg_s) ** 2] * 2, np.deg2rad(k * c.sigma_rot_deg_s) ** 2,
                  [(k * c.sigma_trans_m_s) ** 2] * 2, (k * c.sigma_z_m_s) ** 2]
        return self.P + np.diag(q * dt)

    # --- scan-to-scan odometry and its chain ------------------------------------------------------
    def _q(self, dt: float, k: float = 1.0) -> np.ndarray:
        """Random-walk noise (6,) of the constant-velocity model over ``dt`` s (world axes)."""
        c = self.cfg
        return dt * np.r_[[np.deg2rad(k * c.sigma_tilt_deg_s) ** 2] * 2,
                          np.deg2rad(k * c.sigma_rot_deg_s) ** 2,
                          [(k * c.sigma_trans_m_s) ** 2] * 2, (k * c.sigma_z_m_s) ** 2]

    def _odometry_step(self, t: float, pts: np.ndarray, target: np.ndarray):
        """(motion from the previous scan seen to this one, in the previous sensor frame (4x4); its
        covariance in world axes (6x6)), or (None, None): first scan, a gap, or no evidence."""
        if self.scan_odo is None:
            return None, None
        prev_t, self.seen_t = self.seen_t, t
        if prev_t is None or not 0 < t - prev_t <= self.cfg.gap_s:
            self.scan_odo.reset()
            self.scan_odo.set_target(target)
            self.odo_last = None
            return None, None
        dt = t - prev_t
        if self.last is not None and self.last[0] == prev_t:
            # constant velocity of the localized poses: along a direction that the scans do not constrain
            # the odometry keeps its guess, and its own last step would carry any leak on as a velocity
            guess = self._relative_motion(t)
        elif self.odo_last is not None:
            guess = scale_motion(self.odo_last[0], dt / self.odo_last[1])
        else:
            guess = np.eye(4)
        if self.last is not None:
            R = (self.last[1] @ self.D_acc)[:3, :3] if self.D_acc is not None else self.last[1][:3, :3]
        else:
            R = self.T_init[:3, :3]
        Rb = np.kron(np.eye(2), R)
        Q_loc = Rb.T @ np.diag(self._q(dt)) @ Rb
        D, res = self.scan_odo.step(pts, guess, target)
        if D is None:
            self.odo_last = None
            return None, None
        self.odo_last = (D, dt)
        floor = np.diag([np.deg2rad(self.cfg.odo_floor_deg) ** 2] * 3 + [self.cfg.odo_floor_m ** 2] * 3)
        P_loc = np.linalg.inv(self.cfg.odo_info_scale * res.info_phys + np.linalg.inv(Q_loc)) + floor
        return D, Rb @ P_loc @ Rb.T

    def _level(self, T: np.ndarray, P_rel: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, bool]:
        """The odometry's prediction with the height, roll and pitch of the last pose and their random-walk
        noise: scan-to-scan ICP of a 16-beam sensor biases the tilt (its rings sample the floor and walls
        differently from two poses) and the map may not pin it (no floor); a carried sensor stays level.
        The position is the constant velocity's where it agrees with the odometry's within
        ``cv_odo_agree_m`` (then the map ICP starts narrow: True), else the odometry's (no velocity yet, a
        sudden start: the map ICP starts wide); the heading is the odometry's, with its (scaled)
        covariance."""
        T1 = self.last[1]
        T = T.copy()
        T_cv = self.predict(t)  # constant velocity of the poses (the last pose's height)
        agree = self.prev is not None and np.linalg.norm(T_cv[:2, 3] - T[:2, 3]) <= self.cfg.cv_odo_agree_m
        T[:3, 3] = T_cv[:3, 3] if agree else np.r_[T[:2, 3], T1[2, 3]]
        T[:3, :3] = rotvec_to_matrix([0.0, 0.0, level_rotation(T[:3, :3])[1]]) @ level_rotation(T1[:3, :3])[0]
        # the odometry's translation is biased along weak directions (1 cm a step along a plain corridor,
        # 2.3 m over the office's 18 m of plain walls as a prediction): the position is the constant
        # velocity's, with its uncertainty; the odometry gives the heading (a turn on the spot)
        P = P_rel.copy()
        loose = [0, 1, 3, 4, 5]
        P[loose, :] = 0.0
        P[:, loose] = 0.0
        q = self._q(max(t - self.last[0], 1e-3))
        P[loose, loose] = q[loose]
        return T, self.P + P, agree

    def _chain_check(self, T: np.ndarray, D_rel: np.ndarray,
                     P_rel: np.ndarray) -> tuple[str, np.ndarray | None]:
        """('' or why the map pose ``T`` disagrees with the odometry chain from the anchor, the chain's
        pose); the anchor is the last pose that agreed, carried by the odometry since. The tolerance is
        the larger of ``chain_tol_m`` + ``chain_tol_per_m`` x path and 3 sigma of the chain (its steps'
        covariances summed: along a corridor the odometry knows little and says so)."""
        cfg = self.cfg
        if self.anchor is None:
            return "", None
        T_a, D_a, n, path, P_a = self.anchor
        D = D_a @ D_rel
        T_c = T_a @ D
        path = path + float(np.linalg.norm(D_rel[:3, 3]))
        P_c = P_a + P_rel
        self._next_anchor = (T_a, D, n + 1, path, P_c)
        d_m = float(np.linalg.norm(T_c[:2, 3] - T[:2, 3]))  # horizontal position and heading only (the
        d_deg = abs(float(np.degrees(_wrap(level_rotation(T_c[:3, :3])[1] - level_rotation(T[:3, :3])[1]))))
        # odometry's tilt drifts, see _level)
        tol = max(cfg.chain_tol_m + cfg.chain_tol_per_m * path,
                  3.0 * float(np.sqrt(max(np.linalg.eigvalsh(P_c[3:5, 3:5])[-1], 0.0))))
        tol_deg = max(cfg.chain_tol_deg, 3.0 * float(np.degrees(np.sqrt(max(P_c[2, 2], 0.0)))))
        # the chain says the horizontal position and the heading; height and tilt stay the map pose's
        T_c = T_c.copy()
        T_c[2, 3] = T[2, 3]
        heading = rotvec_to_matrix([0.0, 0.0, level_rotation(T_c[:3, :3])[1]])
        T_c[:3, :3] = heading @ level_rotation(T[:3, :3])[0]
        if d_m > tol or d_deg > tol_deg:
            return (f"the map pose is {d_m:.2f} m / {d_deg:.1f} deg from the scan-to-scan odometry over "
                    f"{path:.1f} m since scan {self.index - n - 1}"), T_c
        return "", T_c

    def _move_anchor(self, T: np.ndarray, consistent: bool, reset: bool):
        """The anchor moves to ``T`` after ``chain_scans`` consistent scans; a disagreement lasting
        ``chain_scans`` scans or ``chain_max_m`` is the odometry's (one bad step): the map's pose is taken."""
        self.chain_bad = 0 if consistent else self.chain_bad + 1
        fresh = (T, np.eye(4), 0, 0.0, np.zeros((6, 6)))
        if reset or self._next_anchor is None:
            self.anchor = fresh
        else:
            _, _, n, path, _ = self._next_anchor
            if ((consistent and n >= self.cfg.chain_scans) or path > self.cfg.chain_max_m
                    or self.chain_bad > self.cfg.chain_scans):
                self.anchor = fresh
                self.chain_bad = 0
            else:
                self.anchor = self._next_anchor
        self._next_anchor = None

    # --- one scan ---------------------------------------------------------------------------------
    def _scan_points(self, scan, gap):
        """The scan's points for registration: (indices, subsampled raw points, the same deskewed with the
        predicted motion where the scan has per-point times, the sweep's time span s, deskewed?)."""
        cfg = self.cfg
        sel = subsample(scan.points, cfg.voxel_m, cfg.max_points, self.rng)
        if len(sel) < cfg.min_points:  # a small room: a finer grid (a few hundred points pin nothing)
            sel = subsample(scan.points, 0.5 * cfg.voxel_m, cfg.max_points, self.rng)
        raw = pts = scan.points[sel]
        span = float(np.ptp(scan.times)) if scan.times is not None else 0.0
        skewed = cfg.deskew and span > 0 and gap is not None and 0 < gap <= cfg.gap_s
        if skewed:
            D = scale_motion(self._relative_motion(scan.timestamp), span / gap)
            pts = deskew(raw, scan.times[sel], D, span)
        return sel, raw, pts, span, skewed

    def _prediction(self, timestamp, D_rel, P_rel, first):
        """(predicted pose, its covariance, what predicted it, the ICP settings): from the scan odometry
        since the last pose (levelled; a narrow ICP where position and odometry agree), else constant
        velocity, the odometry prior or the initial pose."""
        cfg = self.cfg
        if D_rel is not None:
            T_pred, P_pred, agree = self._level(self.last[1] @ D_rel, P_rel, timestamp)
            icp_cfg = narrow(cfg.icp, cfg.narrow_corr_m, cfg.narrow_tukey_m) if agree else cfg.icp
            return T_pred, P_pred, "scan odometry", icp_cfg
        predicted_by = "initial pose" if first else (
            "odometry prior" if self.odometry is not None else "constant velocity")
        return self.predict(timestamp), self.predicted_covariance(timestamp), predicted_by, cfg.icp

    def _search_seed(self, T_pred, P_pred, lost_gap_s):
        """Where a search starts and how far it turns (deg): the prediction with the last pose's height
        and tilt (a gait's bob extrapolates badly), 3 sigma of the heading + 10 deg, or what the sensor
        may have turned unseen in a gap of ``lost_gap_s`` s."""
        T_seed = T_pred.copy()
        if self.last is not None:
            T_seed[2, 3] = self.last[1][2, 3]
            T_seed[:3, :3] = rotvec_to_matrix([0.0, 0.0, level_rotation(T_pred[:3, :3])[1]]) @ \
                level_rotation(self.last[1][:3, :3])[0]
        yaw_range = 3.0 * np.degrees(np.sqrt(P_pred[2, 2])) + 10.0
        if lost_gap_s is not None:
            yaw_range = max(yaw_range, self.cfg.max_yaw_rate_deg_s * lost_gap_s)
        return T_seed, yaw_range

    @with_one_blas_thread
    def step(self, scan) -> tuple[ScanReport, np.ndarray | None]:
        t_start, c_start = time.perf_counter(), time.process_time()
        cfg = self.cfg
        gap = None if self.last is None else scan.timestamp - self.last[0]
        first = self.last is None
        lost_gap = gap is not None and gap > cfg.gap_s
        sel, raw, pts, span, skewed = self._scan_points(scan, gap)
        D_step, P_step = self._odometry_step(scan.timestamp, pts, pts if skewed else scan.points)
        D_rel = P_rel = None
        if D_step is not None and self.D_acc is not None and not first and not lost_gap:
            D_rel, P_rel = self.D_acc @ D_step, self.P_acc + P_step
        ctx = dict(scan=scan, t_start=t_start, c_start=c_start, pts=pts, gap=gap, lost_gap=lost_gap,
                   D_step=D_step, P_step=P_step, D_rel=D_rel, P_rel=P_rel)
        if self.verifier is not None:
            if D_step is None:
                self.verifier = None  # the odometry broke: the candidates cannot be carried; search again
            else:
                return self._verify(ctx)
        T_pred, P_pred, predicted_by, icp_cfg = self._prediction(scan.timestamp, D_rel, P_rel, first)
        info_pred = np.linalg.inv(P_pred)
        storey = self.map.storey_at(T_pred[2, 3])
        mp, mn, _, tree = self._submap(storey)
        planes = self.surfaces.planes(storey)
        res = register(pts, T_pred, tree, mp, mn, icp_cfg,
                       corr_start_m=2.0 * cfg.icp.corr_start_m if first else None,
                       planes=planes, T_prior=T_pred, prior_info_phys=info_pred)
        for _ in range(cfg.deskew_iterations if skewed else 0):
            # the sweep's motion from the registered pose, not only the prediction (the velocity of
            # two noisy poses alone makes the deskew, and so the next pose, oscillate)
            D = scale_motion(invert(self.last[1]) @ res.T, span / gap)
            pts = deskew(raw, scan.times[sel], D, span)
            res = register(pts, res.T, tree, mp, mn, icp_cfg, corr_start_m=icp_cfg.corr_end_m, planes=planes,
                           T_prior=T_pred, prior_info_phys=info_pred)
        ctx["pts"] = pts
        radius = float(np.clip(cfg.max_speed_m_s * (gap or 0.0), cfg.recovery_min_radius_m,
                               cfg.recovery_max_radius_m))
        reach = radius + 0.5  # no result may move farther than this from the prediction
        why = self._why_not(res, T_pred, reach, pts)
        jump = (not why and not first and not lost_gap
                and self._innovation(res, T_pred, info_pred) > cfg.max_innovation)
        state, how = TRACKING, None
        if first and not why and not jump:
            how = "prediction"
        if lost_gap or jump or why:
            T_seed, yaw_range = self._search_seed(T_pred, P_pred, gap if lost_gap else None)
            verify = not first and (lost_gap or (self.lost_streak > 0 and D_rel is None))
            cand, alts = self._search(pts, T_seed, P_pred, radius, storey, tree, mp, mn, planes,
                                      min(180.0, yaw_range),
                                      n_icp=cfg.verify.max_candidates if verify else None)
            if verify:
                return self._start_verify(ctx, alts, T_pred, P_pred, reach, res)
            cwhy = self._why_not(cand, T_pred, reach, pts, recovery=True)
            better = cand is not None and cand.n_matched > res.n_matched + 0.02 * len(pts)
            if cand is not None and not cwhy and (why or jump or better
                                                  or lost_gap):
                res, why, how = cand, "", "search"
                recovered = True
            else:
                recovered = False
            if why:
                state = LOST
            elif jump and not recovered:
                state, why = DEGRADED, "the registered pose jumped from the prediction"
            elif recovered and not first:
                state = RECOVERED
                if self.look_alikes:
                    why = f"{self.look_alikes} look-alike pose(s) matched as well; the prediction chose"
        map_info = True
        chain_why = ""
        if state in (TRACKING, DEGRADED) and how is None and D_rel is not None:
            # the step's covariance only: the accumulated part since the last localized scan is in the chain
            chain_why, T_c = self._chain_check(res.T, D_rel, ctx["P_step"])
            if chain_why:  # the map pose is kept (the odometry may be the one that drifted: duplex's small
                # rooms), but not vouched for until the two agree again
                state, why = DEGRADED, chain_why
        return self._finish(ctx, res, state, how, why, T_pred, P_pred, info_pred, storey, mp,
                            predicted_by, map_info, consistent=not chain_why)

    def _finish(self, ctx, res, state, how, why, T_pred, P_pred, info_pred, storey, mp, predicted_by,
                map_info=True, consistent=True):
        """The covariance update, the state from the sigmas, the report and the bookkeeping of a scan."""
        cfg, scan, pts = self.cfg, ctx["scan"], ctx["pts"]
        lost_gap = ctx["lost_gap"]
        if state == LOST:
            P_post = P_pred
        elif how == "search":
            reset = np.diag([1 / np.deg2rad(2.0) ** 2] * 3 + [1 / 0.3 ** 2] * 3)  # a search forgets the past
            P_post = np.linalg.inv(res.info_phys + reset)
        elif not map_info:
            P_post = P_pred
        else:
            P_post = np.linalg.inv(res.info_phys + info_pred)
        sig_m, sig_deg = _sigmas(P_post)
        held = list(res.degenerate) if state != LOST else list(AXES)
        if state == TRACKING:
            if held or sig_m > cfg.tracking_sigma_m or sig_deg > cfg.tracking_sigma_deg:
                state = DEGRADED
                why = ("directions held by the prediction: " + ", ".join(held)) if held \
                    else f"weak constraint (sigma {sig_m:.3f} m, {sig_deg:.2f} deg)"
        if state in (DEGRADED, TRACKING) and sig_m > cfg.lost_sigma_m:
            state, why = LOST, f"position sigma {sig_m:.2f} m: the prediction has nothing left to say"
        report = ScanReport(self.index, scan.timestamp, scan.source, state, res.fitness, res.rmse_m,
                            1e3 * (time.perf_counter() - ctx["t_start"]), len(scan.points), len(pts),
                            res.iterations, res.condition, res.degenerate, storey,
                            gap_s=ctx["gap"] if lost_gap else None, recovery=how, n_matched=res.n_matched,
                            n_not_in_bim=res.n_plane,
                            constrained_by={"map": [a for a in AXES if a not in held], "prediction": held,
                                            "predicted_by": predicted_by},
                            min_eigenvalue=float(res.eigenvalues[0]) if res.eigenvalues is not None else 0.0,
                            sigma_m=sig_m, sigma_deg=sig_deg, reason=why or "")
        self.index += 1
        if state == LOST:
            self._lost(ctx, P_pred)
            report.cpu_ms = 1e3 * (time.process_time() - ctx["c_start"])
            return report, None
        if sig_m <= 0.05 and cfg.learn_surfaces and res.unmatched is not None and len(res.unmatched):
            if storey not in self.surfaces.footprints:
                self.surfaces.footprints[storey] = (*mp[:, :2].min(axis=0), *mp[:, :2].max(axis=0))
            pw = pts[res.unmatched] @ res.T[:3, :3].T + res.T[:3, 3]
            self.surfaces.observe(report.index, storey, pw, res.T[:3, 3], len(pts))
        if state in (TRACKING, DEGRADED, RECOVERED):
            self.shares = (self.shares + [res.n_matched / max(len(pts), 1)])[-20:]
        if state == TRACKING:
            self._watch_elements(pts, res.T, storey, report.index)
        if self.last is not None and not lost_gap and how != "search":
            self.prev = self.last
        else:
            self.prev = None
        self.last = (scan.timestamp, res.T)
        self.P = P_post
        self.D_acc, self.P_acc = np.eye(4), np.zeros((6, 6))
        self.lost_streak = 0
        self._move_anchor(res.T, consistent, reset=how is not None or ctx["D_rel"] is None)
        report.time_ms = 1e3 * (time.perf_counter() - ctx["t_start"])
        report.cpu_ms = 1e3 * (time.process_time() - ctx["c_start"])
        return report, res.T

    def _lost(self, ctx, P_pred):
        """Bookkeeping of a lost scan: the odometry since the last localized scan goes on if it can."""
        self.P = P_pred
        self.lost_streak += 1
        self._next_anchor = None
        if ctx["D_rel"] is not None:
            self.D_acc, self.P_acc = ctx["D_rel"], ctx["P_rel"]
        elif not ctx["lost_gap"] and ctx["D_step"] is not None and self.D_acc is not None:
            self.D_acc, self.P_acc = self.D_acc @ ctx["D_step"], self.P_acc + ctx["P_step"]
        else:
            self.D_acc = None

    def _lost_report(self, ctx, why: str, res: IcpResult | None = None, how: str | None = None):
        scan = ctx["scan"]
        fit, rmse, n_m = ((res.fitness, res.rmse_m, res.n_matched) if res is not None
                          else (0.0, float("inf"), 0))
        report = ScanReport(self.index, scan.timestamp, scan.source, LOST, fit, rmse, 0.0, len(scan.points),
                            len(ctx["pts"]), 0, 0.0, list(AXES), None,
                            gap_s=ctx["gap"] if ctx["lost_gap"] else None, recovery=how, n_matched=n_m,
                            constrained_by={"map": [], "prediction": list(AXES), "predicted_by": "search"},
                            reason=why)
        self.index += 1
        self.lost_streak += 1
        self._next_anchor = None
        self.D_acc = None  # the candidates carry their own poses
        report.time_ms = 1e3 * (time.perf_counter() - ctx["t_start"])
        report.cpu_ms = 1e3 * (time.process_time() - ctx["c_start"])
        return report, None

    # --- elements off their planned place ----------------------------------------------------------
    def _submap(self, storey):
        """The storey's map without the elements left out (``suspects``); the BIM map's own when none."""
        out = self.map.submap(storey)
        gone = [e for e in self.suspects if self.suspects[e]["storey"] == storey]
        if not gone:
            return out
        key = (storey, tuple(sorted(gone)))
        if key not in self._subs:
            from scipy.spatial import cKDTree

            mp, mn, el, _ = out
            keep = ~np.isin(el, gone)
            self._subs[key] = (mp[keep], mn[keep], el[keep], cKDTree(mp[keep]))
        return self._subs[key]

    def _watch_elements(self, pts, T, storey, index: int):
        """Count, per element, the tracking scans that see it off its planned surface; leave it out of the
        tracker's map once that is its rule (``suspect_*``)."""
        cfg = self.cfg
        mp, mn, el, tree = self._submap(storey)
        pw = pts @ T[:3, :3].T + T[:3, 3]
        d, idx = tree.query(pw, k=1, distance_upper_bound=cfg.narrow_corr_m)
        ok = np.nonzero(np.isfinite(d))[0]
        q, n, e = mp[idx[ok]], mn[idx[ok]], el[idx[ok]]
        # off: farther than suspect_residual_m from the planned face, or nearest to a face turned away
        # (inside the planned wall: moved by less than its thickness)
        facing = np.einsum("ij,ij->i", n, T[:3, 3] - q) > 0
        is_off = ~facing | (np.abs(np.einsum("ij,ij->i", n, pw[ok] - q)) > cfg.suspect_residual_m)
        ids, counts = np.unique(e[e >= 0], return_counts=True)
        for i in ids[counts >= cfg.suspect_min_points]:
            off = float(np.mean(is_off[e == i]))
            seen, bad = self.watch.get(int(i), (0, 0))
            seen, bad = seen + 1, bad + (off > cfg.suspect_share)
            self.watch[int(i)] = (seen, bad)
            if bad >= cfg.suspect_min_scans and bad >= 0.8 * seen and int(i) not in self.suspects:
                self.suspects[int(i)] = {**self.map.element_label(int(i)), "storey": storey,
                                         "from_scan": index, "scans_off": bad, "scans_seen": seen}

    # --- recovery verification -------------------------------------------------------------------
    def _start_verify(self, ctx, alts, T_pred, P_pred, reach, res):
        """Keep the search's candidates that pass as evidence; the scan is lost while they are verified."""
        pts = ctx["pts"]
        P_t = P_pred[3:5, 3:5]
        cands = []
        for r in alts:
            if self._why_not(r, T_pred, reach, pts, recovery=True):
                continue
            d = r.T[:2, 3] - T_pred[:2, 3]
            cands.append((r.T, r.n_matched / max(len(pts), 1), float(d @ np.linalg.solve(P_t, d))))
        self.verifier = Verifier(cands, self.cfg.verify) if cands else None
        self.v_cov = P_pred
        why = (f"searched: {len(cands)} candidate pose(s) to verify over the next scans" if cands
               else f"searched: no candidate pose ({res.n_matched} BIM matches at the prediction)")
        return self._lost_report(ctx, why, res, how="search")

    def _verify(self, ctx):
        cfg, pts = self.cfg, ctx["pts"]
        T0 = self.verifier.hyps[0].T
        storey = self.map.storey_at(T0[2, 3])
        mp, mn, _, tree = self._submap(storey)
        planes = self.surfaces.planes(storey)
        icp_cfg = narrow(cfg.icp, cfg.narrow_corr_m, cfg.narrow_tukey_m)
        info = np.linalg.inv(np.diag([np.deg2rad(1.0) ** 2] * 3 + [0.05 ** 2] * 3))

        def evaluate(T):
            r = register(pts, T, tree, mp, mn, icp_cfg, planes=planes, T_prior=T, prior_info_phys=info)
            return r, self._why_not(r, T, 0.5, pts, recovery=True)

        res, why = self.verifier.advance(ctx["D_step"], evaluate)
        if res is None:
            if not self.verifier.hyps:
                self.verifier = None
            return self._lost_report(ctx, why)
        n = self.verifier.n
        self.verifier = None
        ctx["lost_gap"] = False
        P_pred = self.v_cov
        return self._finish(ctx, res, RECOVERED, "search", f"verified over {n} scans", res.T, P_pred,
                            np.linalg.inv(P_pred), storey, mp, "search, verified")


    def _why_not(self, res: IcpResult | None, T_pred, reach, pts, recovery: bool = False) -> str:
        """Why a registration is not evidence for its pose ('' when it is). A search result must match
        ``recovery_share`` of the share of BIM matches that recent tracked scans had (a look-alike room
        next door matches some walls, not as many as the right pose)."""
        cfg = self.cfg
        if res is None:
            return "no candidate"
        need = max(cfg.min_matched, cfg.min_matched_share * len(pts))
        if recovery and self.shares:
            need = max(need, cfg.recovery_share * float(np.median(self.shares)) * len(pts))
        if res.n_matched < need:
            return f"{res.n_matched} points matched on BIM surfaces (< {need:.0f})"
        if res.rmse_m > cfg.max_rmse_m:
            return f"inlier RMSE {res.rmse_m:.3f} m (> {cfg.max_rmse_m})"
        if self.shares and res.n_matched < cfg.min_share_drop * float(np.median(self.shares)) * len(pts):
            return (f"{res.n_matched} points matched on BIM surfaces, under {cfg.min_share_drop:.0%} of the "
                    f"recent scans' share")
        if np.linalg.norm(res.T[:3, 3] - T_pred[:3, 3]) > reach:
            return f"registered {np.linalg.norm(res.T[:3, 3] - T_pred[:3, 3]):.2f} m from the prediction"
        return ""

    def _innovation(self, res: IcpResult, T_pred, info_pred) -> float:
        d = pose_delta(res.T, T_pred, 1.0)
        if np.linalg.norm(d[3:]) < 0.1 and np.linalg.norm(d[:3]) < np.deg2rad(3.0):
            return 0.0
        return float(d @ info_pred @ d)

    # --- recovery ---------------------------------------------------------------------------------
    def _field(self, storey, z: float, mp, mn) -> PlanField:
        key = (storey, round(z / 0.25))
        if key not in self.fields:
            rc = self.cfg.recovery
            zc = key[1] * 0.25
            self.fields[key] = PlanField(mp, mn, zc - rc.band_below_m, zc + rc.band_above_m, rc)
        return self.fields[key]

    def _search(self, pts, T_pred, P_pred, radius, storey, tree, mp, mn, planes,
                yaw_range_deg: float = 180.0, n_icp: int | None = None):
        """Plan correlation within ``radius`` of the prediction, the best candidates refined by ICP: (the
        refined candidate with the most BIM matches or None, every distinct refined candidate on all
        points when ``n_icp`` asks for that many, else [])."""
        field_ = self._field(storey, T_pred[2, 3], mp, mn)
        rcfg = self.cfg.recovery if n_icp is None else replace(self.cfg.recovery, n_icp=n_icp)
        cands = plan_search(pts, T_pred, radius, field_, rcfg, self.rng, yaw_range_deg)
        if not cands:
            return None, []
        # each candidate refined on a few hundred points (from 0.2 m / 3 deg), the best one on all
        icp = replace(self.cfg.icp, max_iterations=2 * self.cfg.icp.max_iterations)
        sub = pts[:: max(1, len(pts) // 400)]
        refined = [register(sub, T, tree, mp, mn, icp, corr_start_m=0.5, planes=planes) for _, T in cands]
        top = max(r.n_matched for r in refined)
        # a building repeats itself (rooms along a corridor): of the candidates that match about as
        # well as the best, the one the prediction finds likeliest
        P_t = P_pred[3:5, 3:5]
        ties = [r for r in refined if r.n_matched >= 0.95 * top]
        best = min(ties, key=lambda r: float((d := r.T[:2, 3] - T_pred[:2, 3]) @ np.linalg.solve(P_t, d)))
        self.look_alikes = sum(np.linalg.norm(r.T[:2, 3] - best.T[:2, 3]) > 1.0 for r in ties)
        full = lambda r: register(pts, r.T, tree, mp, mn, self.cfg.icp,  # noqa: E731
                                  corr_start_m=self.cfg.icp.corr_end_m, planes=planes)
        if n_icp is None:
            return full(best), []
        out = []
        for r in sorted(refined, key=lambda r: -r.n_matched):  # distinct: 0.3 m or 10 deg apart
            f = full(r)
            if all(np.linalg.norm(f.T[:3, 3] - o.T[:3, 3]) > 0.3
                   or rotation_error_rad(f.T[:3, :3], o.T[:3, :3]) > np.deg2rad(10.0) for o in out):
                out.append(f)
        return (max(out, key=lambda r: r.n_matched) if out else full(best)), out


def track(bim_map: BimMap, scans, T_init: np.ndarray, config: TrackerConfig | None = None, odometry=None,
          on_scan=None, progress: ProgressFn = no_progress, cancelled: CancelFn | None = None,
          total: int = 0, return_tracker: bool = False):
    """Track an iterable of scans. Returns (reports, timestamps, poses) of the localized scans (and the
    Tracker, with its learned not-in-BIM surfaces, with ``return_tracker``). ``on_scan(scan, report, T)``
    is called after each scan (T None when lost)."""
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
        progress(k + 1, total, f"scan {k + 1}: {report.state}, {report.n_matched} BIM matches")
    out = reports, np.array(stamps), np.array(poses).reshape(-1, 4, 4)
    return (*out, tracker) if return_tracker else out
