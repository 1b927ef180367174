"""Three orthogonal (Manhattan) vanishing points from line segments, with or without a prior rotation.

Frames: ``R_cam_from_manhattan`` (3x3 rotation) maps Manhattan-frame coordinates to the OpenCV camera
frame (x right, y down, z forward); its column k is the k-th dominant direction seen from the camera.
With a camera-to-world rotation ``R_wc`` and the world's dominant directions ``M`` (3x3, columns = world
directions, third ≈ vertical, see ``bim_directions``), ``R_cam_from_manhattan = R_wc.T @ M`` and
``R_wc = M @ R_cam_from_manhattan.T`` (``rotation_wc_from_manhattan``).

Residual: a segment with great-circle normal n (``segments.Segments.normals``) supports direction d when
n·d = 0; r = n·d is the sine of the angle between d and the segment's plane through the camera centre.
The refinement minimises Σ wᵢ ρ(nᵢ·R e_k(i)) over R ∈ SO(3) (Gauss-Newton on R ← exp([ω]×) R, Tukey
kernel ρ with a scale that shrinks over the stages, weights wᵢ = segment length in px), reassigning the
segments to their nearest direction at every iteration. Segments within the kernel of two directions
(those along the line joining two VPs) are left out: they carry no information on which one they support.

Vanishing points (``VanishingPoint``): ``dir_cam`` unit, signed to point in front of the camera (z ≥ 0);
``px`` its pixel in the pinhole camera of the segments (``intr.pinhole()``), None when at or near
infinity (|z| tiny or farther than ``FAR_WIDTHS`` = 10 image widths from the image centre).

Vanishing lines (``VanishingLine``): the image of the plane through the camera centre spanned by two
dominant directions d_i, d_j: all pinhole pixels p = (u, v, 1) with (K⁻ᵀ (d_i × d_j))·p = 0, i.e.
a·u + b·v + c = 0 with (a, b, c) ∝ K⁻ᵀ d_k (k the third direction), scaled so that a² + b² = 1 and
b ≥ 0. It passes through VP_i and VP_j (where finite) and is defined even when they are at infinity;
when d_k is the optical axis it is the line at infinity, (a, b, c) = (0, 0, 1).
``vls[k]`` is the line of the pair other than k (the polar of d_k); the horizon is the vanishing line of
the vertical direction. ``slope`` = dv/du = -a/b (image y down), the VL slope of the paper's
Δθ = atan((VL_bim − VL_key) / (1 + VL_bim·VL_key)).

Quality (``quality``: "ok", "weak" or "flagged", ``flag_reason``): a frame is flagged when the rotation is
not determined by its lines (see ``Thresholds``); with a prior, a flagged frame keeps the prior rotation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import Intrinsics
from ..transforms import rotation_error_rad, rotvec_to_matrix
from .segments import Segments

FAR_WIDTHS = 10.0
NOISE_FLOOR_PX = 0.25  # endpoint noise assumed at least: LSD measured 0.01-0.17 px on renders


@dataclass(frozen=True)
class Thresholds:
    """When a frame's VPs are trusted. Defaults and why:

    - ``min_segments`` = 8: fewer segments than that of min_length_px (default 20 px) is a blank wall
      or darkness.
    - the rotation is *determined* when at least two directions have ≥ ``min_direction_segments`` = 2
      segments and the worst axis is known to ``max_rotation_sigma_deg`` (below). One direction leaves
      the rotation about it free. One more segment would fix it, and on the synthetic corridors frames
      with a lone segment on a second direction came to 0.12-0.16°, but among 40 lines of one direction
      and 5 random ones, a lone outlier turned the frame 8.6° from its prior: two are required.
    - a VP is *supported* (``quality`` "ok" needs all three, else "weak") when it has
      ≥ ``min_vp_segments`` = 3 segments totalling ≥ ``min_vp_length_px`` = 120 px and its direction is
      known to ``max_vp_sigma_deg`` = 2° (1-sigma from the fit's covariance).
    - ``max_outlier_fraction`` = 0.7: when more than 70% of the segment length fits none of the three
      directions, the frame is clutter (or not Manhattan) and the fit is not trusted. Measured: the best
      frame through 150 random segments holds 8-22% of their length by chance (20 trials, with and
      without a prior); the York Urban photos hold 53-93%.
    - ``max_prior_change_deg`` = 15°: with a prior, a correction larger than this means the segments
      locked onto another structure (rough poses are off by a few degrees, not tens).
    - ``max_rotation_sigma_deg`` = 1.25°: the worst-determined axis of the rotation (1-sigma from the
      Gauss-Newton information matrix with the pixel residuals' variance, floored at
      ``NOISE_FLOOR_PX`` = 0.25 px, about twice the largest endpoint noise measured on renders) must be
      known to this: the expected error of such an estimate (1.5 sigma ≈ 1.9°) stays below the smallest
      rough error the correction is built for (2°).
    """

    min_segments: int = 8
    min_direction_segments: int = 2
    min_vp_segments: int = 3
    min_vp_length_px: float = 120.0
    max_vp_sigma_deg: float = 2.0
    max_outlier_fraction: float = 0.7
    max_prior_change_deg: float = 15.0
    max_rotation_sigma_deg: float = 1.25


@dataclass
class VanishingPoint:
    axis: int  # column of R_cam_from_manhattan
    dir_cam: np.ndarray  # (3,) unit, camera frame, z >= 0
    px: np.ndarray | None  # (2,) pinhole pixels, None at/near infinity
    confidence: float  # in [0, 1): support / (support + 200 px), damped by the direction's sigma
    n_segments: int
    support_px: float  # total length of the assigned segments
    sigma_deg: float  # 1-sigma direction uncertainty (largest axis), inf when undetermined


@dataclass
class VanishingLine:
    axes: tuple[int, int]  # the two Manhattan axes whose VPs the line joins
    a: float
    b: float
    c: float

    @property
    def slope(self) -> float:
        """dv/du in pinhole pixels (inf for a vertical line)."""
        return -self.a / self.b if abs(self.b) > 1e-15 else float("inf")

    def angle_rad(self) -> float:
        """Direction angle of the line in the image, atan2(dv, du) in (-pi/2, pi/2]."""
        return float(np.arctan2(-self.a, self.b)) if self.b > 1e-15 else np.pi / 2


@dataclass
class ManhattanResult:
    R_cam_from_manhattan: np.ndarray  # (3, 3)
    vps: list[VanishingPoint]  # indexed by axis (0, 1, 2)
    vls: list[VanishingLine]  # vls[k] joins the VPs of the two axes other than k
    assignment: np.ndarray  # (N,) axis per segment, -1 = none
    residuals: np.ndarray  # (N,) n·d of each segment's assigned direction (NaN if none)
    n_segments: int
    quality: str = "ok"
    flag_reason: str | None = None  # why flagged (or, for "weak", which VPs lack support)
    flag_code: str | None = None  # too_few_segments | one_direction | clutter | uncertain | prior_jump
    rotation_sigma_deg: float = float("inf")  # worst-axis 1-sigma of the rotation
    prior_change_deg: float | None = None  # angle between the prior and the estimate
    iterations: int = 0
    info: dict = field(default_factory=dict)

    @property
    def flagged(self) -> bool:
        return self.quality == "flagged"

    def sorted_vps(self) -> list[VanishingPoint]:
        return sorted(self.vps, key=lambda vp: -vp.confidence)

    def horizon(self, vertical_axis: int = 2) -> VanishingLine:
        return self.vls[vertical_axis]


def rotation_wc_from_manhattan(R_cam_from_manhattan: np.ndarray, M_world: np.ndarray) -> np.ndarray:
    """Camera-to-world rotation from the camera's Manhattan frame and the world's (columns = directions)."""
    return np.asarray(M_world, dtype=np.float64) @ np.asarray(R_cam_from_manhattan, dtype=np.float64).T


def vp_pixel(d: np.ndarray, intr: Intrinsics) -> np.ndarray | None:
    """Pinhole pixel of direction ``d`` (either sign), None at or near infinity."""
    d = np.asarray(d, dtype=np.float64)
    if abs(d[2]) < 1e-12:
        return None
    u = intr.fx * d[0] / d[2] + intr.cx
    v = intr.fy * d[1] / d[2] + intr.cy
    centre = ((intr.width - 1) / 2.0, (intr.height - 1) / 2.0)
    if np.hypot(u - centre[0], v - centre[1]) > FAR_WIDTHS * intr.width:
        return None
    return np.array([u, v])


def vanishing_line(d_k: np.ndarray, intr: Intrinsics, axes: tuple[int, int]) -> VanishingLine:
    """The image line of the plane orthogonal to ``d_k`` (through the VPs of the two other axes)."""
    d = np.asarray(d_k, dtype=np.float64)
    # K^-T d for K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    l = np.array([d[0] / intr.fx, d[1] / intr.fy, d[2] - d[0] * intr.cx / intr.fx - d[1] * intr.cy / intr.fy])
    norm = np.hypot(l[0], l[1])
    if norm < 1e-12 * abs(l[2]):  # d_k along the optical axis: the line at infinity
        return VanishingLine(axes, 0.0, 0.0, 1.0)
    l = l / norm
    if l[1] < 0 or (l[1] == 0 and l[0] < 0):
        l = -l
    return VanishingLine(axes, float(l[0]), float(l[1]), float(l[2]))


# --- refinement ---------------------------------------------------------------------------------

def _assign(normals: np.ndarray, R: np.ndarray, c: float):
    """Nearest direction per segment, its residual, and whether it is unambiguous within ``c``."""
    C = normals @ R  # (N, 3): n_i · R e_k
    A = np.abs(C)
    k = np.argmin(A, axis=1)
    r = C[np.arange(len(normals)), k]
    best = np.abs(r)
    second = A.sum(axis=1) - A.max(axis=1) - best
    ok = (best < c) & (second >= c)
    return k, r, ok


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (np.cross has a large per-call overhead)."""
    return np.column_stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]])


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    order = np.argsort(x)
    cw = np.cumsum(w[order])
    return float(x[order][np.searchsorted(cw, 0.5 * cw[-1])])


def _pixel_scale(segs: Segments, d: np.ndarray, sel) -> np.ndarray:
    """Factor turning r = n·d into e = (L/2)·r/sin φ (px): about the distance of a segment's endpoints
    from the line through its midpoint and the VP (φ: angle between the midpoint's ray and d, floored at
    3°). Endpoint noise makes e homoscedastic, unlike r."""
    pin = segs.intr
    mid = segs.midpoints_pinhole[sel]
    m = np.column_stack([(mid[:, 0] - pin.cx) / pin.fx, (mid[:, 1] - pin.cy) / pin.fy, np.ones(len(mid))])
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    sin_phi = np.maximum(np.linalg.norm(_cross(m, d), axis=1), np.sin(np.radians(3.0)))
    return 0.5 * segs.lengths[sel] / sin_phi


def _tukey(e: np.ndarray, w0: np.ndarray, floor: float) -> np.ndarray:
    """Tukey weights at scale max(floor, 4.685 σ̂), σ̂ = 1.4826 · weighted median |e| (95% efficiency)."""
    c = max(floor, 4.685 * 1.4826 * _weighted_median(np.abs(e), w0))
    u = np.clip(e / c, -1.0, 1.0)
    return w0 * (1.0 - u * u) ** 2


def _gn_step(J: np.ndarray, e: np.ndarray, w: np.ndarray) -> np.ndarray:
    H = (J * w[:, None]).T @ J
    return -np.linalg.solve(H + 1e-9 * max(np.trace(H), 1e-30) * np.eye(J.shape[1]), (J * w[:, None]).T @ e)


def _sigma_deg(J: np.ndarray, e: np.ndarray, w: np.ndarray, floor_px: float = NOISE_FLOOR_PX) -> float:
    """Worst-axis 1-sigma (degrees) of a weighted least-squares fit in pixel residuals: s² (JᵀWJ)⁻¹ with
    s² = Σwe²/(n − p), but never below ``floor_px`` of endpoint noise on a segment of mean weight (so a
    few lines that fit by chance, or exactly p of them, do not claim certainty); inf when rank-deficient."""
    p = J.shape[1]
    n = int((w > 0).sum())
    if n < p:
        return float("inf")
    H = (J * w[:, None]).T @ J
    ev = np.linalg.eigvalsh(H)
    if ev[0] <= 1e-9 * max(ev[-1], 1e-300):
        return float("inf")
    s2 = float((w * e * e).sum()) / (n - p) if n > p else 0.0
    s2 = max(s2, floor_px**2 * float(w[w > 0].mean()))
    return float(np.degrees(np.sqrt(s2 / ev[0])))


def refine_rotation(segs: Segments, R0: np.ndarray, stages_deg=(6.0, 3.0, 1.5, 0.8), iterations: int = 6,
                    weights: np.ndarray | None = None, max_noise_deg: float = 2.0):
    """Robust Gauss-Newton on SO(3) (R ← exp([ω]×) R), reassigning segments at each iteration.

    Angular stages minimise Σ w ρ_Tukey(nᵢ·R e_k(i)) with Tukey scales ``stages_deg`` (the angle between a
    direction and a segment's plane) from coarse to fine: the coarse ones widen the basin for priors off
    by several degrees; a stage never narrows the scale below 4.685 times the robust sigma of the
    residuals of the stage before (nor keeps it above ``max_noise_deg`` for that reason: LSD lines hold
    their VP to ~1-2°, wider would let clutter in), so noisy lines are not cut away. A last stage
    minimises the pixel residual of ``_pixel_scale`` (Tukey at max(1 px, 4.685 σ̂)). Weights w =
    segment length (px).
    Returns (R, assignment (-1 = none), residual n·d per segment (NaN if none), worst-axis 1-sigma of
    the rotation in degrees, iterations).
    """
    n = segs.normals
    w0 = segs.lengths if weights is None else np.asarray(weights, dtype=np.float64)
    R = np.array(R0, dtype=np.float64)
    total = 0
    r = np.zeros(len(n))
    ok = np.zeros(len(n), dtype=bool)
    c = np.sin(np.radians(stages_deg[0]))
    for stage_deg in stages_deg:
        if ok.sum() >= 10:
            noise = 4.685 * 1.4826 * _weighted_median(np.abs(r[ok]), w0[ok])
            c = min(c, max(np.sin(np.radians(stage_deg)), min(noise, np.sin(np.radians(max_noise_deg)))))
        else:
            c = np.sin(np.radians(stage_deg))
        for _ in range(iterations):
            total += 1
            k, r, ok = _assign(n, R, c)
            if ok.sum() < 3:
                break
            u = r[ok] / c
            step = _gn_step(_cross(R[:, k[ok]].T, n[ok]), r[ok], w0[ok] * (1.0 - u * u) ** 2)
            R = rotvec_to_matrix(step) @ R
            if np.linalg.norm(step) < 1e-5:  # 0.0006°: the next stage goes on from here
                break
    sigma = float("inf")
    for _ in range(iterations):
        total += 1
        k, r, ok = _assign(n, R, c)
        if ok.sum() < 3:
            break
        d = R[:, k[ok]].T
        scale = _pixel_scale(segs, d, ok)
        e, J = r[ok] * scale, _cross(d, n[ok]) * scale[:, None]
        w = _tukey(e, w0[ok], 1.0)
        sigma = _sigma_deg(J, e, w)
        step = _gn_step(J, e, w)
        R = rotvec_to_matrix(step) @ R
        if np.linalg.norm(step) < 1e-6:
            break
    k, r, ok = _assign(n, R, c)
    return R, np.where(ok, k, -1), np.where(ok, r, np.nan), sigma, total


def _vp_stats(segs: Segments, R: np.ndarray, assignment: np.ndarray, residual: np.ndarray, axis: int):
    """Count, support (px) and 1-sigma (deg, worst tangent axis) of one direction, from its segments'
    pixel residuals."""
    sel = assignment == axis
    count = int(sel.sum())
    support = float(segs.lengths[sel].sum())
    if count < 3:
        return count, support, float("inf")
    d = R[:, axis]
    t1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(d, t1)
    nn = segs.normals[sel]
    scale = _pixel_scale(segs, np.broadcast_to(d, (count, 3)), sel)
    e = residual[sel] * scale
    J = np.column_stack([nn @ t1, nn @ t2]) * scale[:, None]
    return count, support, _sigma_deg(J, e, _tukey(e, segs.lengths[sel], 1.0))


def _result(segs: Segments, R: np.ndarray, assignment, residual, rot_sigma, iterations, th: Thresholds,
            prior: np.ndarray | None) -> ManhattanResult:
    intr = segs.intr
    vps = []
    for axis in range(3):
        count, support, sigma = _vp_stats(segs, R, assignment, residual, axis)
        d = R[:, axis] * (1.0 if R[2, axis] >= 0 else -1.0)
        conf = support / (support + 200.0) / (1.0 + min(sigma, 1e6) ** 2)
        vps.append(VanishingPoint(axis, d, vp_pixel(d, intr), float(conf), count, support, sigma))
    vls = [vanishing_line(R[:, k], intr, tuple(a for a in range(3) if a != k)) for k in range(3)]
    res = ManhattanResult(R, vps, vls, assignment, residual, len(segs), iterations=iterations,
                          rotation_sigma_deg=rot_sigma)
    if prior is not None:
        res.prior_change_deg = float(np.degrees(rotation_error_rad(prior, R)))
    _judge(res, segs, th, prior)
    return res


def _judge(res: ManhattanResult, segs: Segments, th: Thresholds, prior) -> None:
    total_len = float(segs.lengths.sum())
    supported = [vp for vp in res.vps if vp.n_segments >= th.min_vp_segments
                 and vp.support_px >= th.min_vp_length_px and vp.sigma_deg <= th.max_vp_sigma_deg]
    inlier_len = float(segs.lengths[res.assignment >= 0].sum())
    reason = code = None
    n_directions = sum(vp.n_segments >= th.min_direction_segments for vp in res.vps)
    if len(segs) < th.min_segments:
        code = "too_few_segments"
        reason = f"too few line segments ({len(segs)} < {th.min_segments}): blank wall or dark frame"
    elif n_directions < 2:
        code = "one_direction"
        counts = "/".join(str(vp.n_segments) for vp in res.vps)
        reason = (f"only {n_directions} vanishing direction(s) with >= {th.min_direction_segments} segments "
                  f"({counts} per VP): rotation not determined (wall or corner view)")
    elif total_len > 0 and 1.0 - inlier_len / total_len > th.max_outlier_fraction:
        code = "clutter"
        reason = (f"{100 * (1 - inlier_len / total_len):.0f}% of the segment length fits no Manhattan "
                  f"direction (> {100 * th.max_outlier_fraction:.0f}%): clutter")
    elif res.rotation_sigma_deg > th.max_rotation_sigma_deg:
        code = "uncertain"
        reason = (f"rotation uncertain: worst axis 1-sigma {res.rotation_sigma_deg:.2f} deg > "
                  f"{th.max_rotation_sigma_deg} deg")
    elif res.prior_change_deg is not None and res.prior_change_deg > th.max_prior_change_deg:
        code = "prior_jump"
        reason = (f"estimate moved {res.prior_change_deg:.1f} deg from the prior (> "
                  f"{th.max_prior_change_deg} deg): locked onto other structure")
    if reason is not None:
        res.quality, res.flag_reason, res.flag_code = "flagged", reason, code
        if prior is not None:
            res.info["rejected_R"] = res.R_cam_from_manhattan
            res.R_cam_from_manhattan = np.array(prior, dtype=np.float64)
            for vp in res.vps:
                d = prior[:, vp.axis] * (1.0 if prior[2, vp.axis] >= 0 else -1.0)
                vp.dir_cam, vp.px = d, vp_pixel(d, segs.intr)
            res.vls = [vanishing_line(prior[:, k], segs.intr, tuple(a for a in range(3) if a != k))
                       for k in range(3)]
    elif len(supported) < 3:
        res.quality = "weak"
        res.flag_reason = f"only {len(supported)} of 3 vanishing points supported"


# --- entry points -------------------------------------------------------------------------------

def estimate_with_prior(segs: Segments, R_cam_from_manhattan_prior: np.ndarray,
                        thresholds: Thresholds = Thresholds(),
                        stages_deg=(6.0, 3.0, 1.5, 0.8)) -> ManhattanResult:
    """Local search: segments assigned to the prior's three directions, then the robust refinement.

    ``R_cam_from_manhattan_prior`` = R_wc_prior.T @ M_world (see the module docstring). The coarsest
    Tukey scale (6°) covers priors a few degrees off; the assignment is redone at every iteration.
    """
    R0 = np.asarray(R_cam_from_manhattan_prior, dtype=np.float64)
    R, a, r, sigma, it = refine_rotation(segs, R0, stages_deg)
    return _result(segs, R, a, r, sigma, it, thresholds, R0)


def estimate_from_pose(segs: Segments, R_wc_prior: np.ndarray, M_world: np.ndarray | None = None,
                       thresholds: Thresholds = Thresholds()) -> ManhattanResult:
    """``estimate_with_prior`` from a rough camera-to-world rotation and the world's dominant directions
    (columns; default the world axes)."""
    M = np.eye(3) if M_world is None else np.asarray(M_world, dtype=np.float64)
    return estimate_with_prior(segs, np.asarray(R_wc_prior, dtype=np.float64).T @ M, thresholds)


def _canonical(R: np.ndarray) -> np.ndarray:
    """Order prior-free axes: third = the one nearest the image's up (camera -y) and pointing up,
    first = the one nearest camera x, signed +x; right-handed."""
    cols = [R[:, i] for i in range(3)]
    v = max(range(3), key=lambda i: abs(cols[i][1]))
    d2 = cols[v] * (-1.0 if cols[v][1] > 0 else 1.0)
    rest = [i for i in range(3) if i != v]
    h = max(rest, key=lambda i: abs(cols[i][0]))
    d0 = cols[h] * (1.0 if cols[h][0] >= 0 else -1.0)
    d1 = np.cross(d2, d0)
    return np.column_stack([d0, d1, d2])


def ransac_rotation(segs: Segments, n_hypotheses: int = 500, inlier_deg: float = 1.5,
                    rng: np.random.Generator | None = None) -> tuple[np.ndarray, float]:
    """Prior-free Manhattan frame by RANSAC on minimal sets: two segments give VP1 = n₁ × n₂, a third
    gives VP2 = VP1 × n₃ (on its great circle and orthogonal to VP1), VP3 = VP1 × VP2. Segments are
    drawn with probability ∝ length; a hypothesis scores Σ L (1 - (r/τ)²)₊ over each segment's best
    direction. Returns (R, score)."""
    rng = np.random.default_rng(0) if rng is None else rng
    n, L = segs.normals, segs.lengths
    p = L / L.sum()
    idx = rng.choice(len(n), size=(n_hypotheses, 3), p=p)
    v1 = np.cross(n[idx[:, 0]], n[idx[:, 1]])
    v2 = np.cross(v1, n[idx[:, 2]])
    n1, n2 = np.linalg.norm(v1, axis=1), np.linalg.norm(v2, axis=1)
    good = (n1 > 1e-6) & (n2 > 1e-6 * np.maximum(n1, 1e-30))
    v1 = v1[good] / n1[good, None]
    v2 = v2[good] / n2[good, None]
    v3 = np.cross(v1, v2)
    tau = np.sin(np.radians(inlier_deg))
    best_score, best = -1.0, None
    chunk = 256
    for s in range(0, len(v1), chunk):
        V = np.stack([v1[s:s + chunk], v2[s:s + chunk], v3[s:s + chunk]], axis=2)  # (h, 3, 3) columns
        h = len(V)
        r = np.abs(n @ V.transpose(1, 0, 2).reshape(3, 3 * h)).reshape(len(n), h, 3).min(axis=2)  # (N, h)
        score = L @ np.clip(1.0 - (r / tau) ** 2, 0.0, None)
        i = int(np.argmax(score))
        if score[i] > best_score:
            best_score, best = float(score[i]), V[i]
    if best is None:
        return np.eye(3), 0.0
    return best, best_score


def estimate_prior_free(segs: Segments, thresholds: Thresholds = Thresholds(), n_hypotheses: int = 500,
                        seed: int = 0) -> ManhattanResult:
    """RANSAC (``ransac_rotation``) then the robust refinement; axes ordered by ``_canonical``."""
    if len(segs) < 3:
        res = _result(segs, np.eye(3), np.full(len(segs), -1), np.full(len(segs), np.nan), float("inf"),
                      0, thresholds, None)
        return res
    R0, score = ransac_rotation(segs, n_hypotheses, rng=np.random.default_rng(seed))
    R, a, r, sigma, it = refine_rotation(segs, R0, stages_deg=(1.5, 0.8))
    Rc = _canonical(R)
    # re-express the assignment in the canonical axis order
    perm = [int(np.argmax(np.abs(Rc.T @ R[:, i]))) for i in range(3)]
    a = np.where(a >= 0, np.take(perm, np.maximum(a, 0)), -1)
    res = _result(segs, Rc, a, r, sigma, it, thresholds, None)
    res.info["ransac_score"] = score
    return res
