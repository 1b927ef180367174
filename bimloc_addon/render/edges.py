"""Edges of a BIM view: an edge image from a raycast view, and the mesh's 3D feature edges projected
with visibility from the view's depth buffer.

Frames: 3D edges are world (BIM) coordinates, metres; image coordinates are pixels of the pinhole
camera ``intr.pinhole()`` (pixel (0, 0)'s centre at (0, 0)), OpenCV camera axes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics
from .raycast import NO_HIT, MeshScene, View

NEAR_M = 0.05


def edge_image(view: View, depth_jump_rel: float = 0.03, crease_deg: float = 20.0) -> np.ndarray:
    """uint8 mask (255 = edge) of a raycast view: depth discontinuities (relative jump between
    neighbours above ``depth_jump_rel``), normal creases (plane change with normals more than
    ``crease_deg`` apart), element-id boundaries and hit/miss boundaries. The edge pixel is the nearer
    of the two neighbours."""
    d = view.depth.astype(np.float32)
    out = np.zeros(d.shape, dtype=bool)
    cos_crease = np.cos(np.radians(crease_deg))
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        da, db = d[a], d[b]
        jump = np.abs(da - db) > depth_jump_rel * np.minimum(da, db)
        edge = (view.element[a] != view.element[b]) | ((da == 0) != (db == 0)) | jump
        if view.normal is not None:
            plane_change = view.plane[a] != view.plane[b]
            crease = plane_change & (np.einsum("ijk,ijk->ij", view.normal[a], view.normal[b]) < cos_crease)
            edge |= crease
        else:
            edge |= view.plane[a] != view.plane[b]
        nearer_a = (da > 0) & ((db == 0) | (da <= db))
        out[a] |= edge & nearer_a
        out[b] |= edge & ~nearer_a
    return out.astype(np.uint8) * 255


def feature_edges(vertices: np.ndarray, faces: np.ndarray, crease_deg: float = 30.0) -> np.ndarray:
    """(E, 2, 3) float64 world endpoints of the mesh's feature edges: creases (the two faces' normals
    more than ``crease_deg`` apart) and boundary edges (one face, or more than two)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area2 = np.linalg.norm(n, axis=1)
    ok = area2 > 1e-12
    f, n = f[ok], n[ok] / area2[ok, None]
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    owner = np.tile(np.arange(len(f)), 3)
    e.sort(axis=1)
    order = np.lexsort((e[:, 1], e[:, 0]))
    e, owner = e[order], owner[order]
    _, start, count = np.unique(e, axis=0, return_index=True, return_counts=True)
    keep = count != 2
    pair = start[count == 2]
    cos = np.einsum("ij,ij->i", n[owner[pair]], n[owner[pair + 1]])
    crease = np.zeros(len(start), dtype=bool)
    crease[count == 2] = cos < np.cos(np.radians(crease_deg))
    sel = e[start[keep | crease]]
    return np.stack([v[sel[:, 0]], v[sel[:, 1]]], axis=1)


@dataclass
class ProjectedEdges:
    """Visible samples of the feature edges in one view."""

    points_world: np.ndarray  # (N, 3) sample points on visible edge parts, metres
    px: np.ndarray  # (N, 2) their pinhole pixels
    edge_index: np.ndarray  # (N,) which feature edge each sample lies on
    segments_px: np.ndarray  # (S, 4) visible runs as pinhole segments x1, y1, x2, y2
    segments_world: np.ndarray  # (S, 2, 3) the runs' 3D endpoints

    def __len__(self) -> int:
        return len(self.px)

    def subset(self, index) -> ProjectedEdges:
        """These samples at ``index`` (the runs are kept)."""
        return ProjectedEdges(self.points_world[index], self.px[index], self.edge_index[index],
                              self.segments_px, self.segments_world)

    def raster(self, shape, thickness: int = 1) -> np.ndarray:
        """uint8 image (255 = edge) of the visible runs."""
        import cv2

        img = np.zeros(shape, dtype=np.uint8)
        for x1, y1, x2, y2 in np.round(self.segments_px).astype(np.int32):
            cv2.line(img, (int(x1), int(y1)), (int(x2), int(y2)), 255, thickness)
        return img


def project_edges(edges_world: np.ndarray, intr: Intrinsics, T_wc: np.ndarray, view: View | None = None,
                  step_px: float = 3.0, depth_tol_rel: float = 0.02, depth_tol_m: float = 0.02,
                  min_run_px: float = 6.0, scene: MeshScene | None = None,
                  occluded=None) -> ProjectedEdges:
    """Sample the 3D edges every ~``step_px`` pixels in the view of ``intr``'s pinhole at ``T_wc``,
    clipped to the near plane and the image, and keep the samples that are seen: with ``view`` (a
    raycast at the same pose) those not behind its depth buffer, z <= buffer (1 + rel) + tol; else with
    ``scene`` those whose own ray from the camera meets nothing before them (the same tolerances, on
    the ray length; far fewer rays than a view); with neither, every sample in the image. ``occluded``
    (a test ``(camera points, px, rel, tol) -> mask``) overrides both."""
    pin = intr.pinhole()
    w, h = pin.width, pin.height
    R, t = T_wc[:3, :3], T_wc[:3, 3]
    E = np.asarray(edges_world, dtype=np.float64).reshape(-1, 2, 3)
    P = (E - t) @ R  # camera frame
    z0, z1 = P[:, 0, 2], P[:, 1, 2]
    front = (z0 > NEAR_M) | (z1 > NEAR_M)
    idx = np.flatnonzero(front)
    a, b = P[idx, 0].copy(), P[idx, 1].copy()
    # clip to the near plane
    for p, q in ((a, b), (b, a)):
        behind = p[:, 2] < NEAR_M
        s = (NEAR_M - p[behind, 2]) / (q[behind, 2] - p[behind, 2])
        p[behind] = p[behind] + s[:, None] * (q[behind] - p[behind])
    K = pin.K
    ua = (a @ K.T)[:, :2] / a[:, 2:3]
    ub = (b @ K.T)[:, :2] / b[:, 2:3]
    # clip the image segments to the image (Liang-Barsky): image parameter range [s0, s1]
    s0, s1 = _clip_to_rect(ua, ub, np.array([-0.5, -0.5]), np.array([w - 0.5, h - 0.5]))
    keep = s1 > s0
    idx, a, b, ua, ub, s0, s1 = idx[keep], a[keep], b[keep], ua[keep], ub[keep], s0[keep], s1[keep]
    if occluded is None:
        occluded = (_buffer_test(view) if view is not None
                    else _ray_test(scene, T_wc) if scene is not None else None)
    if occluded is not None and len(idx):
        # coarse pass: drop edges none of whose samples every 4 steps is visible
        rep, _, _, pc, px = _sample(a, b, ua, ub, s0, s1, K, 4 * step_px)
        seen = np.zeros(len(idx), dtype=bool)
        seen[rep[_visible(pc, px, occluded, w, h, depth_tol_rel, depth_tol_m)]] = True
        idx, a, b, ua, ub, s0, s1 = idx[seen], a[seen], b[seen], ua[seen], ub[seen], s0[seen], s1[seen]
    rep, start, n, pc, px = _sample(a, b, ua, ub, s0, s1, K, step_px)
    vis = _visible(pc, px, occluded, w, h, depth_tol_rel, depth_tol_m)
    pts_world = pc @ R.T + t
    segs_px, segs_w = _runs(vis, rep, start, n, px, pts_world, min_run_px)
    return ProjectedEdges(pts_world[vis], px[vis], idx[rep[vis]], segs_px, segs_w)


def _sample(a, b, ua, ub, s0, s1, K, step_px):
    """Samples every ~step_px image pixels on camera-frame segments a-b over image parameters s0..s1:
    (segment of each sample, first sample of each segment, samples per segment, camera points, px)."""
    length = np.linalg.norm(ub - ua, axis=1) * (s1 - s0)
    n = np.clip(np.ceil(length / step_px).astype(np.int64) + 1, 2, 4096)
    rep = np.repeat(np.arange(len(a)), n)
    start = np.cumsum(n) - n
    k = np.arange(n.sum()) - np.repeat(start, n)
    s = s0[rep] + (s1 - s0)[rep] * k / np.repeat(n - 1, n)
    # the image parameter s maps to the 3D parameter lam perspective-correctly
    za, zb = a[rep, 2], b[rep, 2]
    lam = s * za / (s * za + (1 - s) * zb)
    pc = a[rep] + lam[:, None] * (b[rep] - a[rep])
    px = (pc @ K.T)[:, :2] / pc[:, 2:3]
    return rep, start, n, pc, px


def _visible(pc, px, occluded, w, h, depth_tol_rel, depth_tol_m) -> np.ndarray:
    """Samples inside the image and not occluded (``occluded(pc, px, inside, rel, tol) -> mask``)."""
    vis = (px[:, 0] >= -0.5) & (px[:, 0] < w - 0.5) & (px[:, 1] >= -0.5) & (px[:, 1] < h - 0.5)
    if occluded is not None and vis.any():
        vis[vis] = ~occluded(pc[vis], px[vis], depth_tol_rel, depth_tol_m)
    return vis


def _buffer_test(view: View):
    """Occlusion from a view's depth buffer (z-depth at the sample's pixel)."""
    h, w = view.depth.shape

    def occluded(pc, px, rel, tol):
        ui = np.clip(np.round(px[:, 0]).astype(np.int64), 0, w - 1)
        vi = np.clip(np.round(px[:, 1]).astype(np.int64), 0, h - 1)
        buf = np.where(view.element[vi, ui] == NO_HIT, np.inf, view.depth[vi, ui].astype(np.float64))
        return pc[:, 2] > buf * (1 + rel) + tol

    return occluded


def _ray_test(scene: MeshScene, T_wc: np.ndarray):
    """Occlusion by casting one ray per sample from the camera centre towards it."""

    def occluded(pc, px, rel, tol):
        dist = np.linalg.norm(pc, axis=1)
        dirs = (pc / dist[:, None]) @ T_wc[:3, :3].T
        t, _ = scene.cast(np.broadcast_to(T_wc[:3, 3], dirs.shape), dirs)
        return dist > t * (1 + rel) + tol

    return occluded


def _clip_to_rect(ua: np.ndarray, ub: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Parameter range [s0, s1] of the segments ua + s (ub - ua), s in [0, 1], inside the rectangle
    lo..hi (s1 <= s0 when outside)."""
    d = ub - ua
    s0, s1 = np.zeros(len(ua)), np.ones(len(ua))
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in (0, 1):
            for bound, sign in ((lo[k], -1.0), (hi[k], 1.0)):
                p, q = sign * d[:, k], sign * (bound - ua[:, k])
                r = q / p
                s0 = np.where(p < 0, np.maximum(s0, r), s0)
                s1 = np.where(p > 0, np.minimum(s1, r), s1)
                s1 = np.where((p == 0) & (q < 0), -1.0, s1)
    return s0, s1


def _runs(vis, rep, start, n, px, pts_world, min_run_px):
    """Maximal runs of consecutive visible samples on each edge, as segments."""
    if not len(vis):
        return np.zeros((0, 4)), np.zeros((0, 2, 3))
    v = vis.astype(np.int8)
    first_of_edge = np.zeros(len(v), dtype=bool)
    first_of_edge[start] = True
    prev = np.concatenate([[0], v[:-1]])
    prev[first_of_edge] = 0
    nxt = np.concatenate([v[1:], [0]])
    last_of_edge = np.zeros(len(v), dtype=bool)
    last_of_edge[start + n - 1] = True
    nxt[last_of_edge] = 0
    begins = np.flatnonzero((v == 1) & (prev == 0))
    ends = np.flatnonzero((v == 1) & (nxt == 0))
    seg = np.hstack([px[begins], px[ends]])
    long_enough = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) >= min_run_px
    return seg[long_enough], np.stack([pts_world[begins], pts_world[ends]], axis=1)[long_enough]


def _max_buffer_test(zmax: np.ndarray, scale: float):
    """Occlusion from a low-resolution z-buffer (``inf`` where the ray missed), optionally holding the
    farthest depth of each pixel's neighbourhood (then a sample is occluded only when it lies behind every
    surface around its pixel)."""
    h, w = zmax.shape

    def occluded(pc, px, rel, tol):
        ui = np.clip(np.round((px[:, 0] + 0.5) / scale - 0.5).astype(np.int64), 0, w - 1)
        vi = np.clip(np.round((px[:, 1] + 0.5) / scale - 0.5).astype(np.int64), 0, h - 1)
        return pc[:, 2] > zmax[vi, ui] * (1 + rel) + tol

    return occluded


class EdgeModel:
    """A mesh's raycast scene plus its feature edges, for repeated edge views.

    The edges are binned once into cubic cells of ``cell_m`` (by midpoint, each cell with the radius
    that encloses its edges) so that a view touches only the cells inside its frustum and nearer than
    the farthest surface it sees (``visible_edges``): the cost follows what the camera sees, not the
    model's size."""

    def __init__(self, scene: MeshScene, crease_deg: float = 30.0, cell_m: float = 2.0):
        self.scene = scene
        self.edges_world = feature_edges(scene.vertices, scene.faces, crease_deg)
        E = self.edges_world
        mid = 0.5 * (E[:, 0] + E[:, 1]) if len(E) else np.zeros((0, 3))
        half = 0.5 * np.linalg.norm(E[:, 1] - E[:, 0], axis=1) if len(E) else np.zeros(0)
        key = np.floor(mid / cell_m).astype(np.int64)
        cells, inverse = np.unique(key, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        self.cell_order = np.argsort(inverse, kind="stable")  # edge indices grouped by cell
        self.cell_start = np.searchsorted(inverse[self.cell_order], np.arange(len(cells) + 1))
        self.cell_centre = (cells + 0.5) * cell_m
        reach = np.linalg.norm(mid - self.cell_centre[inverse], axis=1) + half if len(E) else np.zeros(0)
        self.cell_radius = np.zeros(len(cells))
        np.maximum.at(self.cell_radius, inverse, reach)

    def view_edges(self, intr: Intrinsics, T_wc: np.ndarray, view: View | None = None,
                   **kw) -> ProjectedEdges:
        """Visible edge samples: against ``view``'s depth buffer when given, else by a ray per sample."""
        return project_edges(self.edges_world, intr, T_wc, view, scene=self.scene, **kw)

    def cull(self, intr: Intrinsics, T_wc: np.ndarray, max_depth_m: float = np.inf) -> np.ndarray:
        """Indices of the edges in the cells that reach into the pinhole view's frustum and nearer than
        ``max_depth_m`` (z-depth)."""
        pin = intr.pinhole()
        P = (self.cell_centre - T_wc[:3, 3]) @ T_wc[:3, :3]
        r = self.cell_radius
        keep = (P[:, 2] > NEAR_M - r) & (P[:, 2] - r <= max_depth_m)
        # the four side planes through the camera centre, inward unit normals
        for a, f, c, size in ((0, pin.fx, pin.cx, pin.width), (1, pin.fy, pin.cy, pin.height)):
            for edge_px, sign in ((-0.5, 1.0), (size - 0.5, -1.0)):
                n = np.zeros(3)
                n[a], n[2] = sign * f, -sign * (edge_px - c)
                keep &= P @ (n / np.linalg.norm(n)) >= -r
        cells = np.flatnonzero(keep)
        if not len(cells):
            return np.zeros(0, dtype=np.int64)
        starts, ends = self.cell_start[cells], self.cell_start[cells + 1]
        counts = ends - starts
        pos = np.repeat(starts - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())
        return self.cell_order[pos]

    def visible_edges(self, intr: Intrinsics, T_wc: np.ndarray, step_px: float = 4.0,
                      buffer_scale: int = 4, depth_tol_rel: float = 0.03, depth_tol_m: float = 0.03,
                      dilate: int = 1, **kw) -> ProjectedEdges:
        """Visible edge samples from ONE visibility pass: a raycast z-buffer at 1/``buffer_scale`` of the
        pinhole resolution (``_max_buffer_test``; ``dilate`` > 1 takes each pixel's farthest depth over a
        ``dilate`` square), with the edges culled to the frustum and the farthest depth that buffer sees
        (``cull``). Against the full-resolution buffer on 8 duplex views (scale 4, no dilation): 0.6% of
        the visible samples missed, 8.5% more kept (near depth discontinuities), 12 ms CPU instead of a ray
        per sample (10-40 ms)."""
        import cv2

        pin = intr.pinhole()
        s = float(buffer_scale)
        low = Intrinsics(max(1, int(np.ceil(pin.width / s))), max(1, int(np.ceil(pin.height / s))),
                         pin.fx / s, pin.fy / s, (pin.cx + 0.5) / s - 0.5, (pin.cy + 0.5) / s - 0.5)
        view = self.scene.render(low, T_wc, outputs=(), stride=2)
        z = np.where(view.hit, view.depth, np.inf).astype(np.float32)
        zmax = cv2.dilate(z, np.ones((dilate, dilate), np.uint8)) if dilate > 1 else z
        finite = np.isfinite(zmax)
        far = float(zmax[finite].max()) * (1 + depth_tol_rel) + depth_tol_m if finite.all() else np.inf
        idx = self.cull(pin, T_wc, far)
        pe = project_edges(self.edges_world[idx], pin, T_wc, step_px=step_px, depth_tol_rel=depth_tol_rel,
                           depth_tol_m=depth_tol_m, occluded=_max_buffer_test(zmax, s), **kw)
        pe.edge_index = idx[pe.edge_index]
        return pe
