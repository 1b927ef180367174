"""Camera translation with the rotation held: from a keyframe's line segments against the BIM's projected
edges, and from a depth image by point-to-plane ICP against the BIM mesh.

Frames: poses are camera-to-world ``T_wc`` (OpenCV axes), metres; image coordinates are pixels of the
pinhole camera of the segments (``Segments.intr``), pixel (0, 0)'s centre at (0, 0).

Edges: every visible BIM edge sample X (world) whose 3D edge runs along Manhattan direction k is matched
to the nearest keyframe pixel on a segment assigned to k (a distance transform per direction, so a
vertical door jamb never pulls towards a horizontal skirting line); the residual is the signed distance
of π(X) to that segment's infinite line. Gauss-Newton (Huber weights, gate shrinking per stage) on the
three translation parameters; the direction along which no edge constrains the camera (the information
matrix's weak eigenvector) is left unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics
from ..render.edges import ProjectedEdges
from .segments import Segments


@dataclass
class LineMaps:
    """Per Manhattan direction: for every cell of a grid ``scale`` times coarser than the image, the
    nearest keyframe segment (index, -1 none) and the distance to its raster (image px)."""

    nearest: list[np.ndarray]  # 3 x (h, w) int32 segment index
    distance: list[np.ndarray]  # 3 x (h, w) float32 image px
    normals: np.ndarray  # (S, 2) unit image normals of the segments' lines
    offsets: np.ndarray  # (S,) line offsets: normal . p = offset on the line
    scale: int = 2

    def lookup(self, axis: int, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest segment and distance (px) at integer pixels inside the image."""
        u, v = u // self.scale, v // self.scale
        return self.nearest[axis][v, u], self.distance[axis][v, u]


def line_maps(segs: Segments, assignment: np.ndarray, scale: int = 2) -> LineMaps:
    """Rasterise the keyframe's segments per assigned direction at 1/``scale`` resolution and
    distance-transform each raster (the residuals use the exact lines; the maps only pick them)."""
    import cv2

    W, H = segs.intr.width, segs.intr.height
    w, h = -(-W // scale), -(-H // scale)
    p = segs.px_pinhole
    d = p[:, 2:] - p[:, :2]
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    normals = np.column_stack([-d[:, 1], d[:, 0]])
    offsets = np.einsum("ij,ij->i", normals, p[:, :2])
    nearest, distance = [], []
    for k in range(3):
        ids = np.flatnonzero(assignment == k)
        raster = np.full((h, w), -1, dtype=np.int32)
        for i in ids:
            x1, y1, x2, y2 = np.floor(p[i] / scale).astype(np.int64)  # the cells lookup() reads
            cv2.line(raster, (int(x1), int(y1)), (int(x2), int(y2)), int(i), 1)
        free = (raster < 0).astype(np.uint8)
        if free.all():
            nearest.append(np.full((h, w), -1, dtype=np.int32))
            distance.append(np.full((h, w), np.inf, dtype=np.float32))
            continue
        dist, labels = cv2.distanceTransformWithLabels(free, cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL)
        zero_idx = np.flatnonzero(free.ravel() == 0)  # labels number the zero pixels in scan order
        near = raster.ravel()[zero_idx[labels.ravel() - 1]].reshape(h, w)
        nearest.append(near)
        distance.append(dist * float(scale))
    return LineMaps(nearest, distance, normals, offsets, scale)


def edge_axes(edges_world: np.ndarray, M_world: np.ndarray, max_angle_deg: float = 5.0) -> np.ndarray:
    """Manhattan direction (column of ``M_world``) each 3D edge runs along, -1 for oblique edges."""
    d = edges_world[:, 1] - edges_world[:, 0]
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    c = np.abs(d @ M_world)
    k = np.argmax(c, axis=1)
    return np.where(c[np.arange(len(k)), k] >= np.cos(np.radians(max_angle_deg)), k, -1)


@dataclass
class EdgeFit:
    T_wc: np.ndarray
    cost_before: float  # mean truncated point-to-line distance (px) at the start
    cost_after: float
    n_matched: int
    iterations: int
    weak_direction: np.ndarray | None  # world unit direction no edge constrained (left as it was)
    rival_cost: float = float("inf")  # best cost of a result more than AMBIGUOUS_M away from this one


def edge_cost(maps: LineMaps, axes: np.ndarray, pe: ProjectedEdges, intr: Intrinsics, T_wc: np.ndarray,
              truncate_px: float = 10.0) -> tuple[float, int]:
    """Mean of min(distance to the nearest same-direction keyframe segment raster, ``truncate_px``) over
    the samples, and how many are within the truncation."""
    if not len(pe):
        return truncate_px, 0
    px, inside, _ = _project(intr, T_wc, pe.points_world)
    dist = np.full(len(px), truncate_px)
    k = axes[pe.edge_index]
    ui, vi = np.round(px[:, 0]).astype(np.int64), np.round(px[:, 1]).astype(np.int64)
    for a in range(3):
        sel = inside & (k == a)
        if sel.any():
            dist[sel] = np.minimum(maps.lookup(a, ui[sel], vi[sel])[1], truncate_px)
    return float(dist.mean()), int((dist < truncate_px).sum())


@dataclass
class SegmentSamples:
    """Points every ~``step_px`` along the keyframe's segments assigned to a Manhattan direction."""

    px: np.ndarray  # (N, 2) pinhole pixels
    axis: np.ndarray  # (N,) direction of each point's segment


def segment_samples(segs: Segments, assignment: np.ndarray, step_px: float = 4.0) -> SegmentSamples:
    """Sample the assigned segments (``assignment`` >= 0) every ~``step_px`` pinhole pixels."""
    ids = np.flatnonzero(np.asarray(assignment) >= 0)
    if not len(ids):
        return SegmentSamples(np.zeros((0, 2)), np.zeros(0, dtype=np.int64))
    p = segs.px_pinhole[ids]
    n = np.maximum(np.ceil(segs.lengths[ids] / step_px).astype(np.int64), 1) + 1
    rep = np.repeat(np.arange(len(ids)), n)
    t = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n - 1, n)
    px = p[rep, :2] + t[:, None] * (p[rep, 2:] - p[rep, :2])
    return SegmentSamples(px, np.asarray(assignment)[ids][rep].astype(np.int64))


def reverse_cost(samples: SegmentSamples, axes: np.ndarray, pe: ProjectedEdges, intr: Intrinsics,
                 T_wc: np.ndarray, truncate_px: float = 10.0, scale: int = 4) -> float:
    """Segments -> BIM edges: mean of min(distance from each keyframe segment point to the nearest BIM
    edge sample of the same direction projected at ``T_wc``, ``truncate_px``) (distance transforms at
    1/``scale`` resolution)."""
    import cv2

    if not len(samples.px) or not len(pe):
        return truncate_px
    W, H = intr.width, intr.height
    w, h = -(-W // scale), -(-H // scale)
    px, inside, _ = _project(intr, T_wc, pe.points_world)
    k = axes[pe.edge_index]
    su = np.clip((samples.px[:, 0] / scale).astype(np.int64), 0, w - 1)
    sv = np.clip((samples.px[:, 1] / scale).astype(np.int64), 0, h - 1)
    dist = np.full(len(samples.px), truncate_px)
    for a in range(3):
        mine = samples.axis == a
        if not mine.any():
            continue
        sel = inside & (k == a)
        if not sel.any():
            continue
        free = np.ones((h, w), np.uint8)
        free[(px[sel, 1] / scale).astype(np.int64), (px[sel, 0] / scale).astype(np.int64)] = 0
        d = cv2.distanceTransform(free, cv2.DIST_L2, 3) * float(scale)
        dist[mine] = np.minimum(d[sv[mine], su[mine]], truncate_px)
    return float(dist.mean())


def two_way_cost(maps: LineMaps, samples: SegmentSamples, axes: np.ndarray, pe: ProjectedEdges,
                 intr: Intrinsics, T_wc: np.ndarray, truncate_px: float = 10.0) -> tuple[float, int]:
    """The two-way edge score at ``T_wc``: ``edge_cost`` (BIM edges -> segments) plus ``reverse_cost``
    (segments -> BIM edges), px, and the number of BIM samples matched within the truncation. A
    translation that lays the BIM edges onto a few strong lines but leaves the keyframe's other lines
    unexplained (a neighbouring door jamb, one stair nosing further) scores worse than the true one."""
    fwd, n = edge_cost(maps, axes, pe, intr, T_wc, truncate_px)
    return fwd + reverse_cost(samples, axes, pe, intr, T_wc, truncate_px), n


def _project(intr: Intrinsics, T_wc: np.ndarray, X: np.ndarray):
    """Pinhole pixels of world points, whether each is in front (z > 5 cm) and inside, camera points."""
    P = (X - T_wc[:3, 3]) @ T_wc[:3, :3]
    z = np.maximum(P[:, 2], 1e-6)
    px = np.column_stack([intr.fx * P[:, 0] / z + intr.cx, intr.fy * P[:, 1] / z + intr.cy])
    inside = (P[:, 2] > 0.05) & (px[:, 0] >= 0) & (px[:, 0] <= intr.width - 1) & (px[:, 1] >= 0) & \
        (px[:, 1] <= intr.height - 1)
    return px, inside, P


def grid_search(maps: LineMaps, axes: np.ndarray, pe: ProjectedEdges, intr: Intrinsics, T_wc: np.ndarray,
                radius_m: float = 0.3, step_m: float = 0.1, truncate_px: float = 15.0, max_points: int = 100,
                rng_seed: int = 0, top: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The translation offset (world, m) on a cubic grid of ±``radius_m`` that minimises the truncated
    same-direction edge distance of up to ``max_points`` samples: a start for Gauss-Newton outside the
    local minima that repeated structure (door jambs, tiles) makes. Returns the ``top`` offsets (K, 3)
    and their costs (px), best first."""
    if len(pe) == 0:
        return np.zeros((1, 3)), np.array([truncate_px])
    idx = np.random.default_rng(rng_seed).choice(len(pe), size=min(max_points, len(pe)), replace=False)
    X, k = pe.points_world[idx], axes[pe.edge_index[idx]]
    g = np.arange(-radius_m, radius_m + 1e-9, step_m)
    offsets = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    P = (X[None] - T_wc[:3, 3] - offsets[:, None]) @ T_wc[:3, :3]  # (K, N, 3) camera frame
    z = np.maximum(P[..., 2], 1e-6)
    u = np.round(intr.fx * P[..., 0] / z + intr.cx).astype(np.int64)
    v = np.round(intr.fy * P[..., 1] / z + intr.cy).astype(np.int64)
    inside = (P[..., 2] > 0.05) & (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    u, v = np.where(inside, u, 0), np.where(inside, v, 0)
    dist = np.full(P.shape[:2], truncate_px)
    for a in range(3):
        sel = inside & (k[None] == a)
        dist[sel] = np.minimum(maps.lookup(a, u[sel], v[sel])[1], truncate_px)
    cost = dist.mean(axis=1)
    order = np.argsort(cost)[:top]
    return offsets[order], cost[order]


AMBIGUOUS_M = 0.08  # two edge fits this far apart are different answers (repeated structure)


def align_edges(maps: LineMaps, axes: np.ndarray, pe: ProjectedEdges, intr: Intrinsics, T_wc: np.ndarray,
                gates_px=(25.0, 10.0, 4.0), iterations: int = 2, min_eig_ratio: float = 1e-3,
                starts: int = 4, max_points: int = 200, score=None, polish: int = 3) -> EdgeFit:
    """Translation of ``T_wc`` (rotation held) matching ``pe``'s samples to the keyframe's lines of the
    same Manhattan direction (see the module docstring). Starts: the rough translation and the ``starts``
    best cells of a ±30 cm grid (10 cm), each refined on a ±5 cm grid (5 cm) and scored by ``score(T)``
    (default: the truncated edge cost over all samples); the ``polish`` best that lie more than
    ``AMBIGUOUS_M`` apart are refined by Gauss-Newton on up to ``max_points`` samples and scored again.
    The lowest score wins; the best score of a result more than ``AMBIGUOUS_M`` away is its rival."""
    if score is None:
        def score(T):
            return edge_cost(maps, axes, pe, intr, T)[0]
    T0 = np.array(T_wc, dtype=np.float64)
    cost0 = score(T0)
    trunc = 4 * gates_px[-1] + 4
    coarse, _ = grid_search(maps, axes, pe, intr, T0, 0.3, 0.1, truncate_px=trunc, top=starts)
    sub = pe.subset(np.random.default_rng(0).choice(len(pe), size=min(max_points, len(pe)), replace=False))
    found = []
    for offset in np.vstack([np.zeros(3), coarse]):
        T = T0.copy()
        T[:3, 3] += offset
        fine, _ = grid_search(maps, axes, pe, intr, T, 0.05, 0.05, truncate_px=trunc)
        T[:3, 3] += fine[0]
        found.append(EdgeFit(T, cost0, score(T), 0, 0, None))
    found.sort(key=lambda f: f.cost_after)
    results, origin = [], []
    for f in found:
        if len(results) >= polish:
            break
        if any(np.linalg.norm(f.T_wc[:3, 3] - r.T_wc[:3, 3]) <= AMBIGUOUS_M for r in results):
            continue
        T, it, weak, n_used = _gauss_newton(maps, axes, sub, intr, f.T_wc, gates_px, iterations,
                                            min_eig_ratio)
        results.append(EdgeFit(T, cost0, score(T), n_used, it, weak))
        origin.append(f.T_wc[:3, 3])
    best_i = min(range(len(results)), key=lambda i: results[i].cost_after)
    best = results[best_i]

    def apart(f):  # from the best result and from the start it was polished from
        return min(np.linalg.norm(f.T_wc[:3, 3] - best.T_wc[:3, 3]),
                   np.linalg.norm(f.T_wc[:3, 3] - origin[best_i])) > AMBIGUOUS_M

    rivals = [f.cost_after for f in results + found if apart(f)]  # unpolished starts count as rivals
    best.rival_cost = min(rivals, default=float("inf"))
    return best


def _gauss_newton(maps, axes, pe, intr, T, gates_px, iterations, min_eig_ratio):
    """Gauss-Newton (Huber weights, shrinking gates) on the translation; returns (T, iterations, weak
    direction or None, samples used)."""
    T = np.array(T, dtype=np.float64)
    R = T[:3, :3]
    X = pe.points_world
    k = axes[pe.edge_index] if len(pe) else np.zeros(0, dtype=np.int64)
    it = 0
    weak = None
    n_used = 0
    for gate in gates_px:
        for _ in range(iterations):
            it += 1
            px, ok, P = _project(intr, T, X)
            ui = np.round(np.where(ok, px[:, 0], 0)).astype(np.int64)
            vi = np.round(np.where(ok, px[:, 1], 0)).astype(np.int64)
            seg = np.full(len(X), -1, dtype=np.int64)
            for a in range(3):
                sel = ok & (k == a)
                seg[sel] = maps.lookup(a, ui[sel], vi[sel])[0]
            ok &= seg >= 0
            if ok.sum() < 6:
                break
            s = seg[ok]
            nrm = maps.normals[s]
            r = np.einsum("ij,ij->i", nrm, px[ok]) - maps.offsets[s]
            inl = np.abs(r) < gate
            if inl.sum() < 6:
                break
            # d px / d t = d pi / d P * (-R^T)
            Pz = P[ok][inl]
            zz = Pz[:, 2]
            Jp = np.zeros((len(zz), 2, 3))
            Jp[:, 0, 0] = intr.fx / zz
            Jp[:, 0, 2] = -intr.fx * Pz[:, 0] / zz**2
            Jp[:, 1, 1] = intr.fy / zz
            Jp[:, 1, 2] = -intr.fy * Pz[:, 1] / zz**2
            J = np.einsum("ij,ijk->ik", nrm[inl], Jp) @ (-R.T)
            ri = r[inl]
            huber = np.minimum(1.0, (0.3 * gate) / np.maximum(np.abs(ri), 1e-9))
            H = (J * huber[:, None]).T @ J
            g = (J * huber[:, None]).T @ ri
            ev, V = np.linalg.eigh(H)
            keep = ev > min_eig_ratio * max(ev[-1], 1e-30)
            step = -(V[:, keep] / ev[keep]) @ (V[:, keep].T @ g)
            weak = V[:, 0] if not keep[0] else None
            T[:3, 3] += step
            n_used = int(inl.sum())
            if np.linalg.norm(step) < 1e-4:
                break
    return T, it, weak, n_used


@dataclass
class DepthFit:
    T_wc: np.ndarray
    rms_before_m: float  # robust RMS point-to-plane distance at the start
    rms_after_m: float
    n_points: int
    iterations: int


def depth_grid(depth: np.ndarray, intr: Intrinsics, depth_scale: float = 1000.0, step: int = 8,
               max_range_m: float = 10.0) -> np.ndarray:
    """Camera-frame points (h, w, 3) of a 16-bit depth image (units of 1/``depth_scale`` m) on a grid
    every ``step`` pixels, NaN where the depth is missing or beyond ``max_range_m``; the image is of the
    (possibly distorted) camera ``intr``."""
    d = np.asarray(depth)[::step, ::step].astype(np.float64) / depth_scale
    v, u = np.mgrid[0:depth.shape[0]:step, 0:depth.shape[1]:step]
    ok = (d > 0.1) & (d < max_range_m)
    P = np.full(d.shape + (3,), np.nan)
    P[ok] = intr.back_project(np.column_stack([u[ok], v[ok]]).astype(np.float64), d[ok])
    return P


def depth_points(depth: np.ndarray, intr: Intrinsics, depth_scale: float = 1000.0, step: int = 8,
                 max_range_m: float = 10.0) -> np.ndarray:
    """Camera-frame points (N, 3) of ``depth_grid`` where it has depth."""
    P = depth_grid(depth, intr, depth_scale, step, max_range_m)
    return P[np.isfinite(P[..., 2])]


def align_depth(scene, points_cam: np.ndarray, T_wc: np.ndarray, iterations: int = 12,
                gates_m=(0.5, 0.2, 0.08)) -> DepthFit:
    """Point-to-plane ICP on the translation (rotation held) of camera-frame depth points against the
    BIM mesh (``MeshScene.closest_points``, exact on the triangles); faces are turned towards the
    camera and points farther than the stage's gate from the mesh are left out."""
    T = np.array(T_wc, dtype=np.float64)
    Pc = np.asarray(points_cam, dtype=np.float64)

    def residuals(T, gate):
        Xw = Pc @ T[:3, :3].T + T[:3, 3]
        Q, N = scene.closest_points(Xw)
        N = np.where(np.einsum("ij,ij->i", N, T[:3, 3] - Q)[:, None] < 0, -N, N)
        r = np.einsum("ij,ij->i", N, Xw - Q)
        return N, r, np.linalg.norm(Xw - Q, axis=1) < gate

    rms0 = depth_rms(scene, Pc, T, gates_m[-1])
    it = 0
    for gate in gates_m:
        for _ in range(iterations // len(gates_m) + 1):
            it += 1
            N, r, ok = residuals(T, gate)
            if ok.sum() < 10:
                break
            w = np.minimum(1.0, 0.3 * gate / np.maximum(np.abs(r[ok]), 1e-9))
            J = N[ok]
            H = (J * w[:, None]).T @ J
            g = (J * w[:, None]).T @ r[ok]
            ev, V = np.linalg.eigh(H)
            keep = ev > 1e-3 * max(ev[-1], 1e-30)
            step = -(V[:, keep] / ev[keep]) @ (V[:, keep].T @ g)
            T[:3, 3] += step
            if np.linalg.norm(step) < 1e-5:
                break
    return DepthFit(T, rms0, depth_rms(scene, Pc, T, gates_m[-1]), len(Pc), it)


def depth_rms(scene, points_cam: np.ndarray, T_wc: np.ndarray, truncate_m: float = 0.08) -> float:
    """RMS of the point-to-mesh distances of camera-frame points at ``T_wc``, each truncated at
    ``truncate_m`` (inf without points)."""
    if not len(points_cam):
        return float("inf")
    Xw = np.asarray(points_cam, dtype=np.float64) @ T_wc[:3, :3].T + T_wc[:3, 3]
    Q, _ = scene.closest_points(Xw)
    return float(np.sqrt(np.mean(np.minimum(np.sum((Xw - Q) ** 2, axis=1), truncate_m**2))))
