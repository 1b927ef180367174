"""A person's route through a ``FloorPlan``: stops in the rooms, shortest clear paths between them.

Stops: one per IfcSpace the free space reaches (its most open cell), else the most open cells spread
over the plan (farthest-point order). They are visited nearest-first from the most open one. Between
stops the path is the shortest 8-connected grid path where each step costs its length times
``1 + 2 * max(0, 1 - clearance / 1.0 m)`` (so it keeps to the middle of corridors and doorways), then
simplified to straight legs that stay in the free space. Coordinates: BIM frame XY, metres.
"""

from __future__ import annotations

import numpy as np

from ..errors import GeometryError
from .floorplan import FloorPlan

PREFERRED_CLEARANCE_M = 1.0


def _graph(plan: FloorPlan):
    from scipy.sparse import csr_matrix

    H, W = plan.free.shape
    idx = -np.ones((H, W), dtype=np.int64)
    cells = np.argwhere(plan.free)
    idx[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
    penalty = 1.0 + 2.0 * np.clip(1.0 - plan.clearance / PREFERRED_CLEARANCE_M, 0.0, 1.0)
    rows, cols, w = [], [], []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = cells
        b = a + (di, dj)
        ok = (b[:, 0] >= 0) & (b[:, 0] < H) & (b[:, 1] >= 0) & (b[:, 1] < W)
        a, b = a[ok], b[ok]
        ok = plan.free[b[:, 0], b[:, 1]]
        if di and dj:  # no diagonal squeezing between two blocked cells
            ok &= plan.free[a[:, 0] + di, a[:, 1]] & plan.free[a[:, 0], a[:, 1] + dj]
        a, b = a[ok], b[ok]
        length = np.hypot(di, dj) * plan.cell_m
        cost = length * 0.5 * (penalty[a[:, 0], a[:, 1]] + penalty[b[:, 0], b[:, 1]])
        rows.append(idx[a[:, 0], a[:, 1]])
        cols.append(idx[b[:, 0], b[:, 1]])
        w.append(cost)
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
    g = csr_matrix(
        (np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
        shape=(len(cells), len(cells)),
    )
    return g, idx, cells


def stops(plan: FloorPlan, n_max: int, rng: np.random.Generator) -> np.ndarray:
    """(K, 2) stop positions (K <= n_max): the most open free cell of each space, else spread cells."""
    out = []
    for s in plan.spaces:
        m = s["mask"] & plan.free
        if m.sum() * plan.cell_m**2 < 1.0:
            continue
        c = np.where(m, plan.clearance, -1.0)
        i, j = np.unravel_index(np.argmax(c), c.shape)
        out.append((float(c[i, j]), plan.to_xy(i, j)[0]))
    if out:
        out.sort(key=lambda x: -x[0])
        pts = np.array([p for _, p in out[:n_max]])
        return pts
    # no spaces: farthest-point sampling among open cells (clearance >= 70% of the plan's best)
    c = np.where(plan.free, plan.clearance, 0.0)
    cand = np.argwhere(c >= 0.7 * c.max())
    cand = cand[rng.permutation(len(cand))[:4000]]
    xy = plan.to_xy(cand[:, 0], cand[:, 1])
    first = int(np.argmax(c[cand[:, 0], cand[:, 1]]))
    chosen = [first]
    d = np.linalg.norm(xy - xy[first], axis=1)
    while len(chosen) < n_max and d.max() > 1.5:
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(xy - xy[k], axis=1))
    return xy[chosen]


def route(plan: FloorPlan, n_stops: int, rng: np.random.Generator, min_length_m: float = 0.0):
    """(polyline (N, 2) m, stop indices into the polyline). Visits up to ``n_stops`` stops nearest-first;
    with fewer than two stops, walks from the most open cell to the farthest reachable one."""
    from scipy.sparse.csgraph import dijkstra

    g, idx, cells = _graph(plan)
    pts = stops(plan, max(n_stops, 1), rng)
    i, j = plan.to_cell(pts)
    nodes = idx[i, j]
    if (nodes < 0).any():
        raise GeometryError("a stop fell outside the free space")
    if len(nodes) < 2:
        dist = dijkstra(g, indices=int(nodes[0]))
        far = int(np.argmax(np.where(np.isfinite(dist), dist, -1)))
        nodes = np.array([nodes[0], far])
    # visit order: nearest unvisited stop next
    dist, pred = dijkstra(g, indices=nodes, return_predecessors=True)
    order, left = [0], set(range(1, len(nodes)))
    while left:
        k = min(left, key=lambda q: dist[order[-1], nodes[q]])
        if not np.isfinite(dist[order[-1], nodes[k]]):
            left.discard(k)
            continue
        order.append(k)
        left.discard(k)
    path_cells, stop_at = [int(nodes[order[0]])], [0]
    for a, b in zip(order[:-1], order[1:], strict=True):
        seg, n = [], int(nodes[b])
        while n != nodes[a] and n >= 0:
            seg.append(n)
            n = int(pred[a, n])
        path_cells += seg[::-1]
        stop_at.append(len(path_cells) - 1)
    xy = plan.to_xy(cells[path_cells, 0], cells[path_cells, 1])
    poly, keep = simplify(plan, xy, set(stop_at))
    stop_idx = [keep.index(s) for s in stop_at]
    return poly, stop_idx


def simplify(plan: FloorPlan, xy: np.ndarray, must_keep: set, tol_m: float = 0.15):
    """Greedy line-of-sight simplification: from each kept point jump to the farthest later point whose
    straight leg stays in the free space and within ``tol_m`` of the grid path. Returns (points,
    indices kept)."""
    keep = [0]
    n = len(xy)
    while keep[-1] < n - 1:
        a = keep[-1]
        best = a + 1
        for b in range(a + 2, n):
            if any(a < k < b for k in must_keep):
                break
            if _leg_ok(plan, xy[a], xy[b], xy[a : b + 1], tol_m):
                best = b
            elif b - best > 20:
                break
        keep.append(best)
    return xy[keep], keep


def _leg_ok(plan, p, q, between, tol_m) -> bool:
    n = max(2, int(np.ceil(np.linalg.norm(q - p) / (plan.cell_m * 0.5))))
    s = p + np.linspace(0, 1, n)[:, None] * (q - p)
    if not plan.is_free(s).all():
        return False
    d = q - p
    L = np.linalg.norm(d)
    if L < 1e-9:
        return True
    off = np.abs((between[:, 0] - p[0]) * d[1] - (between[:, 1] - p[1]) * d[0]) / L
    return bool(off.max() <= tol_m)
