"""Surfaces the scans keep seeing but the BIM lacks (a floor, a ceiling): found, confirmed, reported.

After a well-constrained scan, its points without a map counterpart are split into those below the
sensor and those above it (world frame, metres). A horizontal plane among them (a peak of the height
histogram holding ``min_points``) is a candidate; one seen in ``min_scans`` scans at the same height
(within ``tol_m``; one scan for a floor at the storey's elevation) joins the tracker's map as an
infinite plane over the storey's footprint, marked
not-in-BIM. A floor within ``snap_m`` of the storey's elevation is put at the elevation (the BIM's own
figure; the scans only say that a floor is there).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .icp import Planes


@dataclass
class SurfaceConfig:
    min_points: int = 40  # unmatched points on the plane in one scan
    min_share: float = 0.03  # ... and this share of the scan's used points
    min_scans: int = 3
    tol_m: float = 0.04
    snap_m: float = 0.1
    min_clearance_m: float = 0.5  # a floor at least this far below the sensor, a ceiling above


@dataclass
class LearnedSurface:
    kind: str  # 'floor' | 'ceiling'
    storey: str | None
    z_m: float
    source: str  # 'storey elevation' | 'scans'
    first_scan: int
    n_scans: int = 0
    n_points: int = 0

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "storey": self.storey,
            "z_m": self.z_m,
            "height_from": self.source,
            "first_scan": self.first_scan,
            "n_scans": self.n_scans,
            "n_points": self.n_points,
            "in_bim": False,
        }


@dataclass
class SurfaceLearner:
    config: SurfaceConfig = field(default_factory=SurfaceConfig)
    elevations: dict = field(default_factory=dict)  # storey -> elevation m
    footprints: dict = field(default_factory=dict)  # storey -> (xmin, ymin, xmax, ymax)

    def __post_init__(self):
        self.surfaces: list[LearnedSurface] = []
        self._candidates: dict = {}  # (storey, kind) -> list of (scan, z, n)
        self._planes: dict = {}

    def planes(self, storey) -> Planes | None:
        return self._planes.get(storey)

    def observe(self, scan_index: int, storey, points_w: np.ndarray, sensor: np.ndarray, n_used: int) -> None:
        """Unmatched world points of a well-localized scan; may add a surface."""
        cfg = self.config
        have = {s.kind for s in self.surfaces if s.storey == storey}
        for kind, sel in (
            ("floor", points_w[:, 2] < sensor[2] - cfg.min_clearance_m),
            ("ceiling", points_w[:, 2] > sensor[2] + cfg.min_clearance_m),
        ):
            if kind in have:
                for s in self.surfaces:
                    if s.storey == storey and s.kind == kind:
                        n = int(np.sum(np.abs(points_w[:, 2] - s.z_m) < cfg.tol_m))
                        s.n_points += n
                        s.n_scans += n > 0
                continue
            z = points_w[sel, 2]
            if len(z) < cfg.min_points:
                continue
            hist, edges = np.histogram(z, bins=np.arange(z.min() - 0.02, z.max() + 0.04, 0.02))
            smooth = np.convolve(hist, np.ones(3), mode="same")
            k = int(np.argmax(smooth))
            zc = 0.5 * (edges[k] + edges[k + 1])
            near = np.abs(z - zc) < cfg.tol_m
            if near.sum() < max(cfg.min_points, cfg.min_share * n_used):
                continue
            zc = float(np.median(z[near]))
            cands = self._candidates.setdefault((storey, kind), [])
            cands.append((scan_index, zc, int(near.sum())))
            agree = [c for c in cands if abs(c[1] - zc) < cfg.tol_m]
            elev = self._elevation(storey)
            at_elevation = kind == "floor" and elev is not None and abs(zc - elev) <= cfg.snap_m
            if len(agree) >= (1 if at_elevation else cfg.min_scans):  # the BIM's elevation confirms a floor
                self._add(kind, storey, float(np.median([c[1] for c in agree])), agree)

    def _elevation(self, storey) -> float | None:
        elev = self.elevations.get(storey)
        if elev is None and storey is None and len(self.elevations) == 1:  # a one-storey map
            elev = next(iter(self.elevations.values()))
        return elev

    def _add(self, kind, storey, z, agree):
        elev = self._elevation(storey)
        source = "scans"
        if kind == "floor" and elev is not None and abs(z - elev) <= self.config.snap_m:
            z, source = float(elev), "storey elevation"
        s = LearnedSurface(kind, storey, z, source, agree[0][0], len(agree), sum(c[2] for c in agree))
        self.surfaces.append(s)
        box = self.footprints.get(storey, (-np.inf, -np.inf, np.inf, np.inf))
        n = np.array([0.0, 0.0, 1.0 if kind == "floor" else -1.0])
        d = z if kind == "floor" else -z
        old = self._planes.get(storey) or Planes()
        self._planes[storey] = Planes(
            np.vstack([old.normals, n]), np.r_[old.offsets, d], np.vstack([old.boxes, box])
        )
