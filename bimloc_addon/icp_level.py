"""Point-to-plane ICP held level: heading about Z and translation only (4 DOF), for a gravity-aligned cloud.

open3d's ICP solves all 6 degrees of freedom, and where a cloud's floor or ceiling is missing from the BIM
(or furniture stands in for it) it may tilt a level cloud to fit walls better (IfcOpenHouse walks: 1.8°).
Transforms are 4x4 similarities source -> target (BIM, Z up), metres, as in align.py; the scale of
``init`` is kept.
"""

from __future__ import annotations

import numpy as np

from . import align
from .errors import ConvergenceError
from .transforms import rotvec_to_matrix


def tilt_deg(T: np.ndarray) -> float:
    """Angle between the source's up axis, mapped by T, and the target's +Z, degrees."""
    up = T[:3, 2] / np.linalg.norm(T[:3, 2])
    return float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0))))


def levelled(T: np.ndarray, pivot: np.ndarray) -> np.ndarray:
    """T with its tilt removed (its heading and scale kept) and the source point ``pivot`` mapped where T
    maps it."""
    s = np.cbrt(np.linalg.det(T[:3, :3]))
    R = T[:3, :3] / s
    L = rotvec_to_matrix([0.0, 0.0, np.arctan2(R[1, 0], R[0, 0])])
    out = T.copy()
    out[:3, :3] = s * L
    out[:3, 3] = T[:3, 3] + s * (R - L) @ pivot
    return out


def icp_level(source: np.ndarray, target: align.MapLevels, init: np.ndarray,
              voxels_m=(0.3, 0.15, 0.1), max_iterations: int = 20,
              tolerance: float = 1e-5) -> align.AlignResult:
    """4-DOF point-to-plane ICP (Gauss-Newton, Tukey kernel) of ``source`` (N, 3) onto the BIM map
    ``target``, from ``init`` levelled first (``levelled`` about the source's centroid), coarse to fine
    over ``voxels_m``. Fitness and RMSE (point-to-point, of the matched points) are the finest level's."""
    from scipy.spatial import cKDTree

    source = np.asarray(source, dtype=np.float64)
    T = levelled(np.asarray(init, dtype=np.float64), source.mean(axis=0))
    d = np.array([np.inf])
    for k, voxel in enumerate(voxels_m):
        down = np.asarray(align._cloud(source).voxel_down_sample(voxel).points)
        level = target.level(voxel)
        map_points, map_normals = np.asarray(level.points), np.asarray(level.normals)
        tree = cKDTree(map_points)
        reach = (3.0 if k == 0 else 1.5) * voxel
        for _ in range(max_iterations):
            q = align.transform_points(T, down)
            d, i = tree.query(q, distance_upper_bound=reach, workers=-1)
            ok = np.isfinite(d)
            if ok.sum() < 10:
                raise ConvergenceError(f"level ICP: {ok.sum()} correspondences at {voxel} m voxels")
            q, n = q[ok], map_normals[i[ok]]
            r = np.einsum("ij,ij->i", n, q - map_points[i[ok]])
            w = np.where(np.abs(r) < reach, (1.0 - (r / reach) ** 2) ** 2, 0.0)
            centre = q.mean(axis=0)
            arm = q - centre
            J = np.column_stack([n[:, 1] * arm[:, 0] - n[:, 0] * arm[:, 1], n])  # d r / d(yaw, t)
            x = np.linalg.lstsq(J.T @ (w[:, None] * J), -J.T @ (w * r), rcond=1e-9)[0]
            step = np.eye(4)
            step[:3, :3] = rotvec_to_matrix([0.0, 0.0, x[0]])
            step[:3, 3] = centre - step[:3, :3] @ centre + x[1:]
            T = step @ T
            if abs(x[0]) < tolerance and np.linalg.norm(x[1:]) < tolerance:
                break
    ok = np.isfinite(d)
    return align.AlignResult(T, "icp4dof", float(np.sqrt(np.mean(d[ok] ** 2))), fitness=float(ok.mean()))
