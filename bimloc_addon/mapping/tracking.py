"""Track identities across frames: IoU gating, optimal assignment, alpha-beta smoothing on the floor.

The assignment is the Hungarian method (Kuhn-Munkres, shortest augmenting paths, O(n^2 m)) written here in
numpy: scipy is not among the extension's runtime dependencies and OpenCV exposes no assignment solver in
Python. It runs on each connected component of the IoU gate graph, so crowds of separate people cost
almost nothing; a greedy IoU matcher would swap identities where two people's boxes overlap.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def linear_assignment(cost: np.ndarray) -> list[tuple[int, int]]:
    """Minimum-cost matching of a rectangular cost matrix (rows to distinct columns): (row, col) pairs,
    min(n_rows, n_cols) of them."""
    cost = np.asarray(cost, dtype=np.float64)
    if cost.size == 0:
        return []
    if cost.shape[0] > cost.shape[1]:
        return [(i, j) for j, i in linear_assignment(cost.T)]
    n, m = cost.shape
    u, v = np.zeros(n + 1), np.zeros(m + 1)
    p = np.zeros(m + 1, dtype=np.int64)  # p[j]: row (1-based) assigned to column j; column 0 is virtual
    way = np.zeros(m + 1, dtype=np.int64)
    for i in range(1, n + 1):
        p[0], j0 = i, 0
        minv = np.full(m + 1, np.inf)
        used = np.zeros(m + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = p[j0]
            free = ~used
            cur = cost[i0 - 1] - u[i0] - v[1:]
            better = free[1:] & (cur < minv[1:])
            minv[1:][better] = cur[better]
            way[1:][better] = j0
            masked = np.where(free[1:], minv[1:], np.inf)
            j1 = int(np.argmin(masked)) + 1
            delta = masked[j1 - 1]
            u[p[used]] += delta
            v[used] -= delta
            minv[free] -= delta
            j0 = j1
            if p[j0] == 0:
                break
        while j0:
            j1 = way[j0]
            p[j0] = p[j1]
            j0 = j1
    return [(int(p[j]) - 1, j - 1) for j in range(1, m + 1) if p[j]]


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of (N, 4) and (M, 4) boxes x0, y0, x1, y1 -> (N, M)."""
    a, b = np.asarray(a, dtype=np.float64).reshape(-1, 4), np.asarray(b, dtype=np.float64).reshape(-1, 4)
    w = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    h = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = w * h
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(inter > 0, inter / (area_a[:, None] + area_b[None, :] - inter), 0.0)


def gated_assignment(iou: np.ndarray, iou_min: float) -> list[tuple[int, int]]:
    """Maximum-IoU matching restricted to pairs with IoU >= ``iou_min``, solved per connected component
    of the gate graph (union-find over its edges)."""
    n, m = iou.shape
    rows, cols = np.nonzero(iou >= iou_min)
    parent = list(range(n + m))  # rows are nodes 0..n-1, columns n..n+m-1

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for r, c in zip(rows.tolist(), cols.tolist(), strict=True):
        parent[root(r)] = root(n + c)
    groups: dict[int, tuple[list, list]] = {}
    for r in sorted(set(rows.tolist())):
        groups.setdefault(root(r), ([], []))[0].append(r)
    for c in sorted(set(cols.tolist())):
        groups.setdefault(root(n + c), ([], []))[1].append(c)
    pairs = []
    for rs, cs in groups.values():
        if len(rs) == 1 and len(cs) == 1:
            pairs.append((rs[0], cs[0]))
            continue
        sub = iou[np.ix_(rs, cs)]
        for i, j in linear_assignment(np.where(sub >= iou_min, 1.0 - sub, 2.0)):
            if sub[i, j] >= iou_min:
                pairs.append((rs[i], cs[j]))
    return pairs


@dataclass
class Track:
    track_id: int
    cls: str
    box: np.ndarray
    xy: np.ndarray  # smoothed floor position (m)
    z: float
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))  # m/s
    last_time: float = 0.0
    last_frame: int = 0
    hits: int = 1
    missed: int = 0


class IouTracker:
    """Frame-to-frame identities by IoU, positions smoothed with an alpha-beta filter on the floor.

    ``alpha`` weighs a new measurement against the constant-velocity prediction (1 = no smoothing),
    ``beta`` how fast the velocity follows. A track unseen for more than ``max_missed`` frames ends.
    Detections that carry a source identity (``track_ids >= 0``, MOT/COCO ground truth) keep it.
    """

    def __init__(self, iou_min: float = 0.3, max_missed: int = 10, alpha: float = 1.0, beta: float = 0.0):
        self.iou_min, self.max_missed, self.alpha, self.beta = iou_min, max_missed, alpha, beta
        self.tracks: dict[int, Track] = {}
        self._next_id = 1

    def update(self, frame: int, timestamp: float, boxes, classes, positions, source_ids=None):
        """Assign identities to one frame's placed boxes (positions (N, 3), NaN rows are skipped).
        Returns (track_ids (N,), smoothed positions (N, 3)); -1 / NaN for skipped boxes."""
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        n = len(boxes)
        ids = np.full(n, -1, dtype=np.int64)
        out = np.full((n, 3), np.nan)
        valid = np.flatnonzero(np.isfinite(positions).all(axis=1))
        source_ids = np.full(n, -1) if source_ids is None else np.asarray(source_ids)
        live = list(self.tracks.values())
        matched: dict[int, Track] = {}
        by_source = [i for i in valid if source_ids[i] >= 0]
        for i in by_source:
            tid = int(source_ids[i])
            matched[i] = self.tracks.get(tid) or self._new(
                tid, classes[i], boxes[i], positions[i], frame, timestamp
            )
        rest = [i for i in valid if source_ids[i] < 0]
        cand = [t for t in live if t not in matched.values() and t.track_id not in set(source_ids[by_source])]
        if rest and cand:
            iou = iou_matrix(np.array([t.box for t in cand]), boxes[rest])
            same = (
                np.array([t.cls for t in cand], dtype=object)[:, None]
                == np.array([classes[i] for i in rest], dtype=object)[None, :]
            )
            for ti, di in gated_assignment(np.where(same, iou, 0.0), self.iou_min):
                matched[rest[di]] = cand[ti]
        for i in rest:
            if i not in matched:
                matched[i] = self._new(None, classes[i], boxes[i], positions[i], frame, timestamp)
        for i, t in matched.items():
            if t.last_frame != frame or t.hits == 0:
                self._smooth(t, positions[i], timestamp)
            t.box, t.last_frame, t.last_time, t.missed = boxes[i], frame, timestamp, 0
            t.hits += 1
            ids[i] = t.track_id
            out[i] = [*t.xy, t.z]
        seen = {t.track_id for t in matched.values()}
        for t in list(self.tracks.values()):
            if t.track_id not in seen:
                t.missed += 1
                if t.missed > self.max_missed:
                    del self.tracks[t.track_id]
        return ids, out

    def _new(self, tid, cls, box, pos, frame, timestamp) -> Track:
        if tid is None:
            while self._next_id in self.tracks:
                self._next_id += 1
            tid = self._next_id
            self._next_id += 1
        t = Track(
            int(tid),
            cls,
            box,
            np.array(pos[:2], dtype=np.float64),
            float(pos[2]),
            last_time=timestamp,
            last_frame=frame,
            hits=0,
        )
        self.tracks[t.track_id] = t
        return t

    def _smooth(self, t: Track, pos, timestamp: float) -> None:
        if t.hits == 0:  # first measurement
            t.xy, t.z = np.array(pos[:2], dtype=np.float64), float(pos[2])
            return
        if self.alpha >= 1.0 and self.beta == 0.0:  # no smoothing: the measurement as it is
            t.xy, t.z = np.array(pos[:2], dtype=np.float64), float(pos[2])
            return
        dt = max(float(timestamp) - t.last_time, 1e-6)
        pred = t.xy + t.velocity * dt
        res = np.asarray(pos[:2]) - pred
        t.xy = pred + self.alpha * res
        t.velocity = t.velocity + self.beta * res / dt
        t.z = float(pos[2])
