"""Camera translation from a depth image with the rotation held: per Manhattan direction, the offset
that lays the depth points facing that direction onto the BIM planes the camera sees.

With the rotation known, a depth point p (camera frame) lies at X = R p + t in the world; if it lies on a
BIM plane m.X = c whose normal is the Manhattan direction m, then m.t = c - m.(R p). So each direction's
offset m.t is a 1-D search: over offsets within ``radius_m`` of the rough one, the sum of a Gaussian
kernel of each point's distance to its nearest plane coordinate. Points on things the BIM lacks
(furniture, people, a suspended ceiling) mostly land on no plane and add no peak. The few best peaks are
then told apart by how many points land on the BIM's faces themselves (closest points within 3 cm);
where the best has a rival (another peak with ``max_rival`` of its inliers or more) or few inliers, the
direction keeps the rough offset. This needs no correspondences and no closest-point queries, and the
suspended ceiling cannot drag it the way it drags ICP's closest points.

Frames: poses camera-to-world ``T_wc`` (OpenCV axes, BIM frame, metres); depth images of ``intr``
(distortion allowed) in units of 1/``depth_scale`` m.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import Intrinsics
from .translation import depth_grid


@dataclass
class PlaneFit:
    T_wc: np.ndarray
    axes: list = field(default_factory=list)  # per direction: offset_m, points, inliers, rival_ratio, used


def depth_points_normals(depth: np.ndarray, intr: Intrinsics, depth_scale: float = 1000.0, step: int = 8,
                         max_range_m: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (N, 3) of ``translation.depth_grid`` and their unit normals from the grid
    neighbours (central differences); points at depth edges (a neighbour over 40% of the depth away) are
    left out."""
    P = depth_grid(depth, intr, depth_scale, step, max_range_m)
    dx, dy = P[1:-1, 2:] - P[1:-1, :-2], P[2:, 1:-1] - P[:-2, 1:-1]
    c = P[1:-1, 1:-1]
    n = np.cross(dx, dy)
    with np.errstate(invalid="ignore"):
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        reach = 0.4 * c[..., 2]
        smooth = (np.linalg.norm(dx, axis=-1) < reach) & (np.linalg.norm(dy, axis=-1) < reach)
    good = np.isfinite(n).all(-1) & np.isfinite(c).all(-1) & smooth
    return c[good], n[good]


def align_planes(scene, M_world: np.ndarray, points_cam: np.ndarray, normals_cam: np.ndarray,
                 T_wc: np.ndarray, view_intr: Intrinsics, radius_m: float = 0.35, step_m: float = 0.005,
                 sigma_m: float = 0.015, min_points: int = 100, max_rival: float = 0.7,
                 normal_tol_deg: float = 20.0, peaks_kept: int = 3) -> PlaneFit:
    """Translation of ``T_wc`` (rotation held) from depth points and normals (camera frame): see the
    module docstring. The BIM planes are those a raycast of ``view_intr`` (a small pinhole) sees at
    ``T_wc``; each direction of ``M_world`` (columns) is searched on its own."""
    R = T_wc[:3, :3]
    view = scene.render(view_intr, T_wc, outputs=())
    plane_ids = np.unique(view.plane[view.hit])
    pn = scene.plane_normals[plane_ids]
    pd = scene.plane_offsets[plane_ids] + pn @ scene.origin  # world: pn . X = pd
    q, nw = points_cam @ R.T, normals_cam @ R.T
    facing = [np.abs(nw @ M_world[:, k]) > np.cos(np.radians(normal_tol_deg)) for k in range(3)]
    T = np.array(T_wc, dtype=np.float64)
    axes = [{"points": int(f.sum()), "offset_m": 0.0, "inliers": 0, "rival_ratio": None, "used": False}
            for f in facing]
    # best-supported direction first; each later one is checked with the earlier offsets applied, so
    # that its points land on the faces they belong to
    for k in sorted(range(3), key=lambda k: -axes[k]["points"]):
        m = M_world[:, k]
        along = pn @ m
        parallel = np.abs(along) > np.cos(np.radians(3.0))
        if axes[k]["points"] < min_points or not parallel.any():
            continue
        coords = np.sort(pd[parallel] * np.sign(along[parallel]))  # m . X = coord on each plane
        X = q[facing[k]] + T[:3, 3]
        offsets = np.arange(-radius_m, radius_m + 1e-9, step_m)
        x = (X @ m)[None, :] + offsets[:, None]  # (offsets, points): m . X of each point at each offset
        j = np.searchsorted(coords, x)
        dist = np.minimum(np.abs(x - coords[np.clip(j - 1, 0, len(coords) - 1)]),
                          np.abs(x - coords[np.clip(j, 0, len(coords) - 1)]))
        score = np.exp(-0.5 * (dist / sigma_m) ** 2).sum(axis=1)
        # planes are infinite in the 1-D search: a wall's points also fit a door frame 10 cm in front of
        # it. The points that land on the faces themselves decide between the peaks.
        peaks = _peaks(score, int(round(0.05 / step_m)), peaks_kept)
        inliers = [_on_faces(scene, X + offsets[i] * m, 2 * sigma_m) for i in peaks]
        order = np.argsort(inliers)[::-1]
        best, n_best = peaks[order[0]], inliers[order[0]]
        rival = inliers[order[1]] / max(n_best, 1) if len(peaks) > 1 else 0.0
        axes[k].update(offset_m=float(offsets[best]), inliers=n_best, rival_ratio=float(rival),
                       used=rival < max_rival and n_best >= min_points)
        if axes[k]["used"]:
            T[:3, 3] += offsets[best] * m
    return PlaneFit(T, axes)


def _on_faces(scene, X: np.ndarray, tol_m: float) -> int:
    """How many world points lie within ``tol_m`` of the mesh."""
    return int((np.linalg.norm(X - scene.closest_points(X)[0], axis=1) < tol_m).sum())


def _peaks(score: np.ndarray, apart: int, keep: int) -> list[int]:
    """Indices of the ``keep`` highest local maxima of ``score`` at least ``apart`` samples apart that
    reach half the best."""
    out = []
    for i in np.argsort(score)[::-1]:
        if score[i] < 0.5 * score.max() or len(out) == keep:
            break
        if all(abs(int(i) - j) >= apart for j in out):
            out.append(int(i))
    return out
