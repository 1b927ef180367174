"""Scan-to-scan odometry: the motion between two consecutive scans, registered on each other, not the map.

The previous scan is kept as a target: its points on a ``voxel_m`` grid (sensor frame of that scan, m)
with normals (open3d, k nearest neighbours) turned towards its sensor. The new scan's points are
registered on it by open3d's point-to-plane ICP with a Tukey loss, from the constant-velocity guess;
the result is judged and its information computed as for the map (``icp.evaluate_pose``), and the
directions two scans do not constrain (a featureless corridor) keep the guess (the tracker adds the
guess's uncertainty there). What the map cannot say wrongly (a moved wall,
a look-alike) this cannot say either: a 10 Hz VLP-16 gives a few millimetres per step, so a map pose
that disagrees with the odometry chain is suspect (``Tracker``'s consistency check).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..transforms import make_pose, rotvec_to_matrix
from .icp import IcpConfig, IcpResult, evaluate_pose, pose_delta


@dataclass
class OdometryConfig:
    voxel_m: float = 0.2  # target grid
    max_points: int = 4000  # target cap
    knn: int = 12  # normals
    min_fitness: float = 0.5  # share of source points with an inlier on the previous scan, at least
    max_rmse_m: float = 0.06
    max_corr_m: float = 1.0  # open3d ICP: correspondence distance, Tukey width, iterations
    tukey_m: float = 0.1
    max_iterations: int = 30
    icp: IcpConfig = field(default_factory=lambda: IcpConfig(degenerate_ratio=0.05))  # evidence and
    # information at the result; a direction under 5 % of the strongest one keeps the guess (two scans of
    # a plain corridor show ~30 point-equivalents along it, of ~900 across: ring artefacts, no feature)


class ScanOdometry:
    """``step(points, guess)``: the current scan's pose in the previous scan's sensor frame
    (4x4) with its IcpResult, or (None, None) on the first scan or when the registration is no evidence
    (fitness, RMSE); the current scan becomes the next target either way."""

    def __init__(self, config: OdometryConfig | None = None):
        self.cfg = config or OdometryConfig()
        self.target = None  # (points, normals, kd-tree) of the previous scan, its sensor frame
        self.rng = np.random.default_rng(0)

    def reset(self):
        self.target = None

    def set_target(self, points: np.ndarray):
        """Make ``points`` (sensor frame, m; deskewed) the next scan's target."""
        import open3d as o3d
        from scipy.spatial import cKDTree

        from .tracker import subsample

        sel = subsample(points, self.cfg.voxel_m, self.cfg.max_points, self.rng)
        p = points[sel]
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(self.cfg.knn))
        pc.orient_normals_towards_camera_location(np.zeros(3))
        self.target = (p, np.asarray(pc.normals), cKDTree(p))

    def step(self, source: np.ndarray, guess: np.ndarray,
             target_points: np.ndarray | None = None) -> tuple[np.ndarray | None, IcpResult | None]:
        """Register ``source`` (sensor frame, m) on the previous target from ``guess`` (4x4, the current
        pose in the previous frame); then make ``target_points`` (or ``source``) the next target.

        open3d's point-to-plane ICP (Tukey loss) finds the motion; its evidence and information come from
        ``icp.evaluate_pose`` at that motion, and along the directions the two scans leave unconstrained
        (eigenvectors of the information below ``icp.degenerate_*``) the motion is the guess's."""
        out = (None, None)
        if self.target is not None:
            out = self._register(np.asarray(source, dtype=np.float64), np.asarray(guess, dtype=np.float64))
        self.set_target(source if target_points is None else target_points)
        return out

    def _register(self, source, guess):
        import open3d as o3d

        reg = o3d.pipelines.registration
        tp, tn, tree = self.target
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
        tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tp))
        tgt.normals = o3d.utility.Vector3dVector(tn)
        r = reg.registration_icp(src, tgt, self.cfg.max_corr_m, guess,
                                 reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=self.cfg.tukey_m)),
                                 reg.ICPConvergenceCriteria(max_iteration=self.cfg.max_iterations))
        T = np.asarray(r.transformation, dtype=np.float64)
        res = evaluate_pose(source, T, tree, tp, tn, self.cfg.icp)
        if res.fitness < self.cfg.min_fitness or res.rmse_m > self.cfg.max_rmse_m or res.eigenvalues is None:
            return None, None
        H = res.info * self.cfg.icp.residual_sigma_m ** 2
        evals, evecs = np.linalg.eigh(H)
        keep = (evals >= self.cfg.icp.degenerate_ratio * max(evals[-1], 1e-12)) & (
            evals >= self.cfg.icp.degenerate_min_pts)
        d = pose_delta(T, guess, res.scale)
        d = evecs[:, keep] @ (evecs[:, keep].T @ d)  # no motion along unconstrained directions
        T = make_pose(rotvec_to_matrix(d[:3] / res.scale) @ guess[:3, :3], guess[:3, 3] + d[3:])
        return T, replace(res, T=T)


def narrow(cfg: IcpConfig, corr_m: float, tukey_m: float) -> IcpConfig:
    """The map ICP for a start known to a few centimetres: a narrow correspondence radius and kernel from
    the first iteration, so that a wall moved by 0.2 m (or clutter next to a wall) never pulls."""
    return replace(cfg, corr_start_m=max(corr_m, cfg.corr_end_m), tukey_start_m=max(tukey_m, cfg.tukey_end_m))
