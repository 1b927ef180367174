"""Re-localization of a lost scan by 2-D plan correlation: a coarse-to-fine search over a distance field.

The map's vertical faces in the sensor's height band (walls, columns, furniture sides) are rasterised
into a plan image (``cell_m`` cells, BIM frame x/y) and turned into a truncated distance field (metres to
the nearest face, ``cv2.distanceTransform``). The scan's points in the same band, levelled with the
predicted roll and pitch, are scored at every (position, heading) of a coarse grid by their mean squared
(truncated) distance; the best coarse cells are searched again on finer steps, and the best few
distinct poses are refined by ICP. Cost: a few million table look-ups, tens of milliseconds, whatever
the map's size (the field is built once per storey and height band and cached).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..transforms import make_pose, matrix_to_rotvec, rotvec_to_matrix


@dataclass
class RecoveryConfig:
    cell_m: float = 0.1  # plan raster
    band_below_m: float = 0.9  # sensor-relative height band of the slice
    band_above_m: float = 0.6
    trunc_m: float = 0.3  # distances are truncated here
    coarse_step_m: float = 0.4
    coarse_yaw_deg: float = 6.0
    n_points: int = 250  # scan points scored
    n_coarse: int = 24  # coarse candidates refined on the fine grid
    n_icp: int = 3  # distinct fine candidates refined by ICP
    max_range_m: float = 15.0  # scan points farther than this are not scored
    pad_m: float = 25.0  # the field extends this far beyond the map (max range + search radius)


class PlanField:
    """Truncated distance field (m) of the map's vertical faces in a height band, over the map's footprint."""

    def __init__(
        self, points: np.ndarray, normals: np.ndarray, z_lo: float, z_hi: float, cfg: RecoveryConfig
    ):
        import cv2

        sel = (np.abs(normals[:, 2]) < 0.5) & (points[:, 2] >= z_lo) & (points[:, 2] <= z_hi)
        xy = points[sel, :2] if sel.sum() >= 10 else points[:, :2]
        self.cell = cfg.cell_m
        self.origin = xy.min(axis=0) - cfg.pad_m
        size = np.ceil((xy.max(axis=0) + cfg.pad_m - self.origin) / self.cell).astype(int) + 1
        occ = np.full((size[1], size[0]), 255, dtype=np.uint8)
        ij = np.floor((xy - self.origin) / self.cell).astype(int)
        occ[ij[:, 1], ij[:, 0]] = 0
        dist = cv2.distanceTransform(occ, cv2.DIST_L2, 5) * self.cell
        self.field = np.minimum(dist, cfg.trunc_m).astype(np.float32)
        self.trunc = cfg.trunc_m
        self.flat = self.field.ravel()
        self.width = self.field.shape[1]

    def cells(self, xy: np.ndarray) -> np.ndarray:
        """Integer cell coordinates (..., 2) of world xy, clipped to the field."""
        ij = np.floor((xy - self.origin) / self.cell).astype(np.int64)
        h, w = self.field.shape
        return np.clip(ij, 0, [w - 1, h - 1])


def level_rotation(R: np.ndarray) -> tuple[np.ndarray, float]:
    """(the rotation without its heading, the heading in rad) of a sensor-to-world rotation."""
    x = R[:, 0]
    yaw = float(np.arctan2(x[1], x[0]))
    return rotvec_to_matrix([0.0, 0.0, -yaw]) @ R, yaw


def _score(field: PlanField, xy_local: np.ndarray, positions: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """Mean squared truncated distance (m^2), (len(yaws), len(positions)): one gather per candidate point
    (positions rounded to cells; the scan's points within ``max_range_m`` and the field padded by
    ``pad_m``, so no index leaves the field)."""
    pos = field.cells(positions)
    base = pos[:, 1] * field.width + pos[:, 0]
    out = np.empty((len(yaws), len(positions)), dtype=np.float32)
    for k, a in enumerate(yaws):
        c, s = np.cos(a), np.sin(a)
        rot = np.rint((xy_local @ np.array([[c, s], [-s, c]])) / field.cell).astype(np.int64)
        off = rot[:, 1] * field.width + rot[:, 0]
        d = field.flat[base[:, None] + off[None, :]]
        out[k] = np.einsum("ij,ij->i", d, d) / len(off)
    return out


def plan_search(
    pts: np.ndarray,
    T_pred: np.ndarray,
    radius_m: float,
    field: PlanField,
    cfg: RecoveryConfig,
    rng: np.random.Generator,
    yaw_range_deg: float = 180.0,
) -> list[tuple[float, np.ndarray]]:
    """Candidate poses (score m^2, 4x4) for sensor-frame points ``pts`` within ``radius_m`` of the
    predicted position and ``yaw_range_deg`` of its heading, best first (at most ``cfg.n_icp``)."""
    R_level, yaw0 = level_rotation(T_pred[:3, :3])
    lev = pts @ R_level.T  # levelled sensor frame, heading 0
    band = (
        (lev[:, 2] > -cfg.band_below_m)
        & (lev[:, 2] < cfg.band_above_m)
        & (np.linalg.norm(lev[:, :2], axis=1) < cfg.max_range_m)
    )
    xy = lev[band, :2]
    if len(xy) < 20:
        return []
    if len(xy) > cfg.n_points:
        xy = xy[rng.choice(len(xy), cfg.n_points, replace=False)]
    c0 = T_pred[:2, 3]
    step = cfg.coarse_step_m
    k = int(np.ceil(radius_m / step))
    g = np.arange(-k, k + 1) * step
    gx, gy = np.meshgrid(g, g)
    offs = np.column_stack([gx.ravel(), gy.ravel()])
    offs = offs[np.linalg.norm(offs, axis=1) <= radius_m + 1e-9]
    positions = c0 + offs
    yr = np.deg2rad(min(yaw_range_deg, 180.0))
    dyaw = np.deg2rad(cfg.coarse_yaw_deg)
    yaws = yaw0 + (np.arange(-np.pi, np.pi, dyaw) if yr >= np.pi else np.arange(-yr, yr + 1e-9, dyaw))
    coarse = _score(field, xy, positions, yaws)
    flat = np.argsort(coarse, axis=None)[: cfg.n_coarse]
    fine = []
    for f in flat:
        ky, kp = np.unravel_index(f, coarse.shape)
        p, a = positions[kp], yaws[ky]
        for st, ya in ((0.5 * step, 0.5 * dyaw), (0.25 * step, 0.25 * dyaw)):  # the field's cell is the floor
            loc = p + np.array([(i * st, j * st) for i in (-1, 0, 1) for j in (-1, 0, 1)])
            ang = a + np.array([-ya, 0.0, ya])
            s = _score(field, xy, loc, ang)
            i_a, i_p = np.unravel_index(np.argmin(s), s.shape)
            p, a, best = loc[i_p], ang[i_a], float(s[i_a, i_p])
        fine.append((best, p, a))
    fine.sort(key=lambda c: c[0])
    out: list[tuple[float, np.ndarray]] = []
    for best, p, a in fine:  # distinct: 0.3 m or 5 deg apart
        if any(
            np.linalg.norm(p - q[:2, 3]) < 0.3 and abs(_wrap(a - np.arctan2(q[1, 0], q[0, 0]))) < 0.09
            for _, q in out
        ):
            continue
        R = rotvec_to_matrix([0.0, 0.0, a]) @ R_level
        out.append((best, make_pose(R, [p[0], p[1], T_pred[2, 3]])))
        if len(out) >= cfg.n_icp:
            break
    return out


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def heading_error_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.linalg.norm(matrix_to_rotvec(R_a @ R_b.T)))


@dataclass
class VerifyConfig:
    min_scans: int = 2  # scans after the search that every surviving candidate is carried through
    max_scans: int = 50  # still ambiguous after this many: given up (a new search follows)
    max_candidates: int = 5
    max_correction_m: float = 0.2  # a candidate whose registration moves it farther from its odometry
    max_correction_deg: float = 3.0  # ... prediction than this is inconsistent with the motion: dropped
    share_margin: float = 0.08  # mean BIM-matched share ahead of the runner-up by this much: chosen (a
    # point-symmetric building, SmallModelIfc2x3: the mirrored pose matched 0.674 vs 0.634 after 21 scans)
    drop_margin: float = 0.1  # mean share behind the best by this much: dropped
    prior_margin: float = 9.0  # Mahalanobis^2 from the prediction ahead of every other by this: chosen


@dataclass
class Hypothesis:
    T: np.ndarray  # sensor-to-world at the last scan seen
    shares: list  # BIM-matched share of the used points, per scan
    prior_d2: float  # Mahalanobis^2 of its position from the prediction at the search

    @property
    def mean_share(self) -> float:
        return float(np.mean(self.shares))


class Verifier:
    """Candidate poses of a recovery search, verified over the next scans before one is reported.

    Each candidate (a pose in the BIM frame) is carried from scan to scan by the scan-to-scan odometry
    and registered again on the map (``evaluate(T_guess) -> (IcpResult, why)``, the tracker's evidence
    test). A candidate drops out when the map no longer supports it or its registration corrects the
    odometry by more than ``max_correction_m`` / ``_deg`` (it does not move as the sensor moves). After
    ``min_scans``, one survivor, or one clearly ahead in BIM matches, or one the prediction clearly
    prefers, is chosen; several look-alikes keep the scan ``lost`` (a wrong pose is worse than none)."""

    def __init__(self, candidates, cfg: VerifyConfig):
        self.cfg = cfg
        self.hyps = [Hypothesis(T, [share], d2) for T, share, d2 in candidates[: cfg.max_candidates]]
        self.n = 0

    def advance(self, D_step: np.ndarray, evaluate) -> tuple[object | None, str]:
        """Move every candidate by ``D_step`` (the sensor's motion, previous scan's frame) and register it;
        (the chosen IcpResult or None, why none was chosen)."""
        from ..transforms import rotation_error_rad

        self.n += 1
        alive, results = [], []
        for h in self.hyps:
            guess = h.T @ D_step
            res, why = evaluate(guess)
            if res is None or why:
                continue
            corr = np.linalg.norm(res.T[:3, 3] - guess[:3, 3])
            rot = np.degrees(rotation_error_rad(res.T[:3, :3], guess[:3, :3]))
            if corr > self.cfg.max_correction_m or rot > self.cfg.max_correction_deg:
                continue
            h.T = res.T
            h.shares.append(res.n_matched / max(res.n_points, 1))
            alive.append(h)
            results.append(res)
        if alive:
            best = max(h.mean_share for h in alive)
            keep = [i for i, h in enumerate(alive) if h.mean_share >= best - self.cfg.drop_margin]
            alive, results = [alive[i] for i in keep], [results[i] for i in keep]
        self.hyps = alive
        if not alive:
            return None, "no candidate pose of the search held over the following scans"
        if self.n < self.cfg.min_scans:
            return None, f"verifying {len(alive)} candidate pose(s) (scan {self.n} of {self.cfg.min_scans})"
        order = np.argsort([-h.mean_share for h in alive])
        margin = self.cfg.share_margin
        if len(alive) == 1 or alive[order[0]].mean_share >= alive[order[1]].mean_share + margin:
            return results[order[0]], ""
        d2 = np.array([h.prior_d2 for h in alive])
        k = int(np.argmin(d2))
        if np.all(np.delete(d2, k) >= d2[k] + self.cfg.prior_margin):
            return results[k], ""
        if self.n >= self.cfg.max_scans:
            self.hyps = []
        return None, f"{len(alive)} look-alike poses match as well after {self.n} scans: not reported"
