"""Robust point-to-plane ICP of one scan against the BIM map (numpy + scipy kd-tree).

Each iteration pairs a scan point with its nearest map point, keeps the pair only when the map face
looks towards the sensor (its outward normal has a positive component towards the sensor: the far face
of a thin wall or slab never does, so ghost planes are rejected), weighs residuals with a Tukey
biweight whose width shrinks over the iterations (as-built deviations and clutter get weight 0), and
solves the 6-DoF Gauss-Newton step about the sensor's position. Directions the geometry does not
constrain (along a featureless corridor) are found from the eigenvalues of the Hessian and left at the
prediction (solution remapping, Zhang et al. 2016).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..transforms import rotvec_to_matrix


@dataclass
class IcpConfig:
    max_iterations: int = 12
    corr_start_m: float = 0.5  # correspondence search radius at the first iteration
    corr_end_m: float = 0.3  # ... shrinking geometrically to this
    tukey_start_m: float = 0.25 # Tukey width at the first iteration
    tukey_end_m: float = 0.06  # ... shrinking to this (2 sigma of a VLP-16's range noise: clutter on the
    # floor, door leaves and deviations near a surface pull less; measured best on the synth corridor)
    shrink: float = 0.6  # per-iteration factor of the two schedules
    inlier_m: float = 0.1  # |point-to-plane residual| counted as an inlier for fitness and RMSE
    check_normals: bool = True
    degenerate_ratio: float = 1e-3  # eigenvalue / largest below which a direction is unconstrained
    converged_m: float = 1e-3  # step (translation m, rotation rad x 10 m) below which ICP stops


@dataclass
class IcpResult:
    T: np.ndarray  # (4, 4) sensor-to-world
    fitness: float  # share of scan points with an inlier correspondence
    rmse_m: float  # RMSE of the inlier residuals
    iterations: int
    condition: float  # smallest / largest eigenvalue of the (scaled) Hessian
    degenerate: list[str]  # unconstrained directions, e.g. ['tx'] (world axes of the eigenvectors)
    n_points: int


def _tukey(r: np.ndarray, c: float) -> np.ndarray:
    u = np.clip(np.abs(r) / c, 0.0, 1.0)
    return (1.0 - u * u) ** 2


def _pairs(points_w, sensor, tree, map_points, map_normals, radius, check_normals):
    d, idx = tree.query(points_w, k=1, distance_upper_bound=radius)
    ok = np.isfinite(d)
    src = np.nonzero(ok)[0]
    q = map_points[idx[ok]]
    n = map_normals[idx[ok]]
    if check_normals:
        facing = np.einsum("ij,ij->i", n, sensor - q) > 0.0
        src, q, n = src[facing], q[facing], n[facing]
    return src, q, n


def _axis_names(vec: np.ndarray) -> str:
    names = ("rx", "ry", "rz", "tx", "ty", "tz")
    return names[int(np.argmax(np.abs(vec)))]


def register(points_s: np.ndarray, T0: np.ndarray, tree, map_points: np.ndarray, map_normals: np.ndarray,
             cfg: IcpConfig = IcpConfig(), corr_start_m: float | None = None) -> IcpResult:
    """Refine the sensor-to-world pose ``T0`` of sensor-frame points ``points_s`` (N, 3) on the map."""
    T = np.array(T0, dtype=np.float64)
    pts = np.asarray(points_s, dtype=np.float64)
    scale = max(float(np.median(np.linalg.norm(pts, axis=1))), 1.0)  # rotation in metres at this range
    radius = corr_start_m or cfg.corr_start_m
    c = max(cfg.tukey_start_m, cfg.tukey_end_m)
    condition, degenerate, iterations = 1.0, [], 0
    for iterations in range(1, cfg.max_iterations + 1):  # noqa: B007 (the count is reported)
        R, t = T[:3, :3], T[:3, 3]
        pw = pts @ R.T + t
        src, q, n = _pairs(pw, t, tree, map_points, map_normals, radius, cfg.check_normals)
        if len(src) < 6:
            break
        p = pw[src]
        r = np.einsum("ij,ij->i", n, p - q)
        w = _tukey(r, c)
        J = np.hstack([np.cross(p - t, n) / scale, n])
        Jw = J * w[:, None]
        H = Jw.T @ J
        g = Jw.T @ r
        evals, evecs = np.linalg.eigh(H)
        lam_max = max(evals[-1], 1e-12)
        keep = evals > cfg.degenerate_ratio * lam_max
        condition = float(max(evals[0], 0.0) / lam_max)
        degenerate = [_axis_names(evecs[:, k]) for k in np.nonzero(~keep)[0]]
        step = -(evecs[:, keep] @ ((evecs[:, keep].T @ g) / evals[keep]))
        rot = step[:3] / scale
        T_new = np.eye(4)
        T_new[:3, :3] = rotvec_to_matrix(rot) @ R
        T_new[:3, 3] = t + step[3:]
        T = T_new
        radius = max(cfg.corr_end_m, radius * cfg.shrink)
        c = max(cfg.tukey_end_m, c * cfg.shrink)
        if (np.linalg.norm(step[3:]) < cfg.converged_m and np.linalg.norm(rot) * 10.0 < cfg.converged_m
                and radius <= cfg.corr_end_m and c <= cfg.tukey_end_m):
            break
    fitness, rmse = score(pts, T, tree, map_points, map_normals, cfg)
    return IcpResult(T, fitness, rmse, iterations, condition, degenerate, len(pts))


def score(points_s, T, tree, map_points, map_normals, cfg: IcpConfig = IcpConfig()) -> tuple[float, float]:
    """(fitness, inlier RMSE) of sensor-frame points at pose ``T``."""
    pw = points_s @ T[:3, :3].T + T[:3, 3]
    src, q, n = _pairs(pw, T[:3, 3], tree, map_points, map_normals, cfg.corr_end_m, cfg.check_normals)
    r = np.abs(np.einsum("ij,ij->i", n, pw[src] - q))
    inl = r < cfg.inlier_m
    if not inl.any():
        return 0.0, float("inf")
    return float(inl.sum() / max(len(points_s), 1)), float(np.sqrt(np.mean(r[inl] ** 2)))
