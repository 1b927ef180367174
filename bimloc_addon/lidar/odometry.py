"""Scan-to-scan odometry: the motion between two consecutive scans, registered on each other, not the map.

The previous scan is kept as a target: its points on a ``voxel_m`` grid (sensor frame of that scan, m)
with normals (open3d, k nearest neighbours) turned towards its sensor. The new scan's points are
registered on it by the same robust point-to-plane ICP as the map (``icp.register``), starting from the
constant-velocity guess and with that guess as a prior (``prior_info_phys``, 6x6, rotation rad and
translation m, axes of the previous sensor frame): the directions two scans do not constrain (a
featureless corridor) keep the guess and its uncertainty. What the map cannot say wrongly (a moved wall,
a look-alike) this cannot say either: a 10 Hz VLP-16 gives a few millimetres per step, so a map pose
that disagrees with the odometry chain is suspect (``Tracker``'s consistency check).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .icp import IcpConfig, IcpResult, register


@dataclass
class OdometryConfig:
    voxel_m: float = 0.2  # target grid
    max_points: int = 4000  # target cap
    knn: int = 12  # normals
    min_fitness: float = 0.5  # share of source points with an inlier on the previous scan, at least
    max_rmse_m: float = 0.06
    icp: IcpConfig = None  # None: the map's ICP with a 1 m start radius

    def __post_init__(self):
        if self.icp is None:
            self.icp = IcpConfig(corr_start_m=1.0, corr_end_m=0.3, max_iterations=15)


class ScanOdometry:
    """``step(points, guess, prior_info)``: the current scan's pose in the previous scan's sensor frame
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

    def step(self, source: np.ndarray, guess: np.ndarray, prior_info: np.ndarray | None,
             target_points: np.ndarray | None = None) -> tuple[np.ndarray | None, IcpResult | None]:
        """Register ``source`` (sensor frame, m) on the previous target from ``guess`` (4x4, the current
        pose in the previous frame); then make ``target_points`` (or ``source``) the next target."""
        out = (None, None)
        if self.target is not None:
            tp, tn, tree = self.target
            res = register(source, guess, tree, tp, tn, self.cfg.icp, T_prior=guess,
                           prior_info_phys=prior_info)
            if res.fitness >= self.cfg.min_fitness and res.rmse_m <= self.cfg.max_rmse_m:
                out = (res.T, res)
        self.set_target(source if target_points is None else target_points)
        return out


def narrow(cfg: IcpConfig, corr_m: float, tukey_m: float) -> IcpConfig:
    """The map ICP for a start known to a few centimetres: a narrow correspondence radius and kernel from
    the first iteration, so that a wall moved by 0.2 m (or clutter next to a wall) never pulls."""
    return replace(cfg, corr_start_m=max(corr_m, cfg.corr_end_m), tukey_start_m=max(tukey_m, cfg.tukey_end_m))
