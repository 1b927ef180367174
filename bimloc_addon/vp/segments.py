"""Line segments by cv2's LSD, undistorted into the pinhole camera, with their great-circle normals.

Frames and units:
- ``px``: endpoints (x1, y1, x2, y2) in the measured (distorted) image, pixels, pixel (0, 0)'s centre at
  (0, 0).
- ``px_pinhole``: the same endpoints in pixels of the pinhole camera ``intr.pinhole()`` (same fx, fy, cx,
  cy, no distortion), where 3D lines project to straight lines.
- ``normals``: unit normals n = x1 × x2 / |x1 × x2| of the plane through the camera centre and the
  segment, with x = (xn, yn, 1) the back-projected endpoints in normalized camera coordinates (OpenCV
  frame: x right, y down, z forward). A segment supports the vanishing direction d when n·d = 0; |n·d| is
  the sine of the angle between d and that plane.
- ``lengths``: pinhole-pixel lengths; ``widths``: LSD's region widths (px); ``nfa``: -log10(NFA) from
  LSD's advanced refinement (NaN with the standard one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics
from ..errors import InputError

UNDISTORT_MODES = ("auto", "points", "image")
CONTRAST_MODES = ("auto", "none")
CONTRAST_TARGET = 20.0  # grey levels per px: the 99th-percentile gradient a normal photo reaches
LOW_CONTRAST_GAIN = 2.0  # above this stretch the image is low contrast: LSD runs at the coarser scale
LOW_CONTRAST_SCALE = 0.5


@dataclass
class Segments:
    px: np.ndarray  # (N, 4) measured endpoints x1, y1, x2, y2 (distorted pixels)
    px_pinhole: np.ndarray  # (N, 4) endpoints in intr.pinhole() pixels
    normals: np.ndarray  # (N, 3) unit great-circle normals, camera frame
    lengths: np.ndarray  # (N,) pinhole pixels
    widths: np.ndarray  # (N,) pixels
    nfa: np.ndarray  # (N,) -log10(NFA), NaN unless refine="adv"
    intr: Intrinsics  # the pinhole camera of px_pinhole
    undistorted: str = "points"  # how distortion was removed: "none", "points" or "image"

    def __len__(self) -> int:
        return len(self.lengths)

    def subset(self, mask) -> Segments:
        return Segments(self.px[mask], self.px_pinhole[mask], self.normals[mask], self.lengths[mask],
                        self.widths[mask], self.nfa[mask], self.intr, self.undistorted)

    @property
    def midpoints_pinhole(self) -> np.ndarray:
        return 0.5 * (self.px_pinhole[:, :2] + self.px_pinhole[:, 2:])


def max_line_bend_px(intr: Intrinsics, n: int = 9) -> float:
    """Largest sagitta (px) of an image-spanning straight 3D line as the distorted camera sees it.

    Measured on the image's borders and its mid lines: the deviation from the chord of the distorted
    images of straight pinhole lines. ``detect_segments(undistort="auto")`` remaps the image when it
    exceeds ``max_bend_px``.
    """
    if not intr.has_distortion:
        return 0.0
    w, h = intr.width - 1.0, intr.height - 1.0
    t = np.linspace(0.0, 1.0, n)
    worst = 0.0
    pin = intr.pinhole()
    for a, b in (((0, 0), (w, 0)), ((0, h), (w, h)), ((0, 0), (0, h)), ((w, 0), (w, h)),
                 ((0, h / 2), (w, h / 2)), ((w / 2, 0), (w / 2, h))):
        # a straight line in the pinhole image between the undistorted ends of this image line
        ends = intr.undistort_px(np.array([a, b], dtype=np.float64), pin)
        line = ends[0] + t[:, None] * (ends[1] - ends[0])
        xn = (line - [pin.cx, pin.cy]) / [pin.fx, pin.fy]
        d = intr.distort_normalized(xn) * [intr.fx, intr.fy] + [intr.cx, intr.cy]
        chord = d[-1] - d[0]
        normal = np.array([-chord[1], chord[0]]) / max(np.linalg.norm(chord), 1e-12)
        worst = max(worst, float(np.abs((d - d[0]) @ normal).max()))
    return worst


_REMAP_CACHE: dict = {}
_LSD_CACHE: dict = {}


def _undistort_maps(intr: Intrinsics):
    """cv2.remap maps from the distorted image to ``intr.covering_pinhole()`` (which sees all of it, so
    the periphery of a barrel-distorted image is kept), and that pinhole camera."""
    key = intr
    if key not in _REMAP_CACHE:
        import cv2

        pin = intr.covering_pinhole(margin_px=2)
        u, v = np.meshgrid(np.arange(pin.width, dtype=np.float64), np.arange(pin.height, dtype=np.float64))
        xn = np.column_stack([(u.ravel() - pin.cx) / pin.fx, (v.ravel() - pin.cy) / pin.fy])
        src = (intr.distort_normalized(xn) * [intr.fx, intr.fy] + [intr.cx, intr.cy]).astype(np.float32)
        shape = (pin.height, pin.width)
        m1, m2 = cv2.convertMaps(src[:, 0].reshape(shape), src[:, 1].reshape(shape), cv2.CV_16SC2)
        if len(_REMAP_CACHE) > 8:
            _REMAP_CACHE.clear()
        _REMAP_CACHE[key] = (m1, m2, pin)
    return _REMAP_CACHE[key]


def to_gray(image) -> np.ndarray:
    """uint8 single-channel image from gray, BGR or BGRA (uint8, uint16 or float in [0, 1])."""
    import cv2

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.ndim != 2:
        raise InputError(f"expected a gray or colour image, got an array of shape {np.shape(image)}")
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.uint16:
        return (img >> 8).astype(np.uint8)
    return np.clip(np.asarray(img, dtype=np.float64) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def contrast_gain(gray: np.ndarray, target: float = CONTRAST_TARGET, max_gain: float = 8.0) -> float:
    """Gain that brings the image's 99th-percentile gradient magnitude (Sobel, grey levels per px, on
    every second pixel) up to ``target``; 1 for images that reach it (every York Urban photo does)."""
    import cv2

    g = gray[::2, ::2].astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    m = cv2.magnitude(gx, gy).ravel() / 8.0 * 0.5  # /8: Sobel's weights; 0.5: the half-resolution grid
    k = int(0.99 * (len(m) - 1))
    p99 = float(np.partition(m, k)[k]) if len(m) else 0.0
    return float(np.clip(target / max(p99, 1e-3), 1.0, max_gain))


def stretch_contrast(gray: np.ndarray, gain: float) -> np.ndarray:
    """The image's grey levels scaled by ``gain`` about their median (uint8, clipped)."""
    import cv2

    med = float(np.median(gray[::4, ::4]))
    return cv2.convertScaleAbs(gray, alpha=gain, beta=128.0 - gain * med) if gain > 1.0 else gray


def normals_from_endpoints(px_pinhole: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """(N, 3) unit great-circle normals of segments given by pinhole-pixel endpoints (N, 4)."""
    p = np.asarray(px_pinhole, dtype=np.float64).reshape(-1, 4)
    x1 = np.column_stack([(p[:, 0] - intr.cx) / intr.fx, (p[:, 1] - intr.cy) / intr.fy, np.ones(len(p))])
    x2 = np.column_stack([(p[:, 2] - intr.cx) / intr.fx, (p[:, 3] - intr.cy) / intr.fy, np.ones(len(p))])
    n = np.cross(x1, x2)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def segments_from_endpoints(px_pinhole, intr: Intrinsics, px=None) -> Segments:
    """Segments from given pinhole-pixel endpoints (hand-labelled lines, a BIM's projected edges)."""
    p = np.asarray(px_pinhole, dtype=np.float64).reshape(-1, 4)
    n = len(p)
    return Segments(p.copy() if px is None else np.asarray(px, dtype=np.float64).reshape(-1, 4), p,
                    normals_from_endpoints(p, intr.pinhole()), np.hypot(p[:, 2] - p[:, 0], p[:, 3] - p[:, 1]),
                    np.ones(n), np.full(n, np.nan), intr.pinhole(), "none")


def detect_segments(image, intr: Intrinsics, min_length_px: float = 20.0, undistort: str = "auto",
                    refine: str = "std", max_bend_px: float = 8.0, scale: float = 0.8,
                    contrast: str = "auto") -> Segments:
    """LSD line segments of an image taken by the camera ``intr``, undistorted into ``intr.pinhole()``.

    ``min_length_px``: drop segments shorter than this in the pinhole image (short ones carry little
    direction: a ±0.5 px endpoint error on a 20 px segment is ±1.4°). ``undistort``: ``"points"``
    undistorts the LSD endpoints (exact while distorted lines stay straight over a segment: LSD cuts a
    bent line into pieces whose endpoints lie on it), ``"image"`` remaps the image into the pinhole camera
    first (into ``intr.covering_pinhole()`` so no part of the image is lost; ~2 ms; the interpolation
    blurs edges slightly), ``"auto"`` picks ``"image"`` when an image-spanning line bends by more than
    ``max_bend_px`` (``max_line_bend_px``). Measured, rotation error from a 2-5° prior, median (max):
    rendered tiled rooms (640x480, f = 500 px, 8 views): k1 = -0.05 (4 px bend) both ~0.03-0.08°
    (≤ 0.22°); k1 = -0.28 (37 px bend) long edges 0.07° (0.23°) by points vs 0.03° (0.06°) by image,
    short tile edges 0.05° (0.13°) vs 0.13° (0.29°). Synthetic corridor keyframes (Cycles renders,
    k1 = -0.092, 4.3 px bend, 27 non-degenerate frames): points 0.12° (0.45°) with 7 frames flagged,
    image 0.11° (0.50°) with 10 flagged (LSD finds fewer segments in the interpolated image). Hence the
    8 px default.
    ``refine``: LSD's ``"std"`` (fast) or ``"adv"`` (also gives NFA). ``scale``: LSD's
    internal image scale (cv2's default 0.8; 0.5 halves the time).
    ``contrast``: ``"auto"`` stretches a low-contrast image (pale paint under soft light: wall edges of a
    few grey levels, below LSD's fixed gradient threshold of ~5 levels) by ``contrast_gain`` before LSD,
    and where the gain exceeds ``LOW_CONTRAST_GAIN`` runs LSD at ``LOW_CONTRAST_SCALE`` (its stronger
    smoothing keeps the stretched sensor noise from breaking the weak edges up). Images that reach the
    target gradient (every York Urban photo) are untouched. Measured on fast-raycast keyframes of the
    duplex IFC with the contrast cut to a fifth (12 frames): 0 → 53 segments per frame, 12 → 0 frames
    flagged, BIM edges covered 0% → 33% (the normal-contrast frames: 58%). ``"none"``: LSD as is.
    """
    import cv2

    if undistort not in UNDISTORT_MODES:
        raise InputError(f"undistort must be one of {UNDISTORT_MODES}, not {undistort!r}")
    gray = to_gray(image)
    if gray.shape != (intr.height, intr.width):
        raise InputError(f"image is {gray.shape[1]}x{gray.shape[0]} px but the intrinsics are "
                         f"{intr.width}x{intr.height}")
    pin = intr.pinhole()
    mode = "none"
    if intr.has_distortion:
        mode = undistort
        if mode == "auto":
            mode = "image" if max_line_bend_px(intr) > max_bend_px else "points"
    if contrast not in CONTRAST_MODES:
        raise InputError(f"contrast must be one of {CONTRAST_MODES}, not {contrast!r}")
    if contrast == "auto":
        gain = contrast_gain(gray)
        gray = stretch_contrast(gray, gain)
        if gain > LOW_CONTRAST_GAIN:
            scale = min(scale, LOW_CONTRAST_SCALE)
    if mode == "image":
        m1, m2, cover = _undistort_maps(intr)
        gray = cv2.remap(gray, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    flag = {"std": cv2.LSD_REFINE_STD, "adv": cv2.LSD_REFINE_ADV}.get(refine)
    if flag is None:
        raise InputError(f"refine must be 'std' or 'adv', not {refine!r}")
    key = (flag, float(scale))
    if key not in _LSD_CACHE:  # creating a detector costs ~2 ms
        _LSD_CACHE[key] = cv2.createLineSegmentDetector(flag, scale)
    lines, widths, _prec, nfa = _LSD_CACHE[key].detect(gray)
    if lines is None:
        return segments_from_endpoints(np.zeros((0, 4)), intr).subset(slice(0, 0))
    lines = lines.reshape(-1, 4).astype(np.float64)
    widths = widths.reshape(-1).astype(np.float64)
    nfa = np.full(len(lines), np.nan) if nfa is None else nfa.reshape(-1).astype(np.float64)
    if mode == "image":
        px, px_pin, inside = _from_covering_pinhole(lines, intr, pin, cover)
        widths, nfa = widths[inside], nfa[inside]
    elif mode == "points":
        px = lines
        px_pin = intr.undistort_px(lines.reshape(-1, 2), pin).reshape(-1, 4)
    else:
        px = px_pin = lines
    lengths = np.hypot(px_pin[:, 2] - px_pin[:, 0], px_pin[:, 3] - px_pin[:, 1])
    keep = lengths >= min_length_px
    return Segments(px[keep], px_pin[keep], normals_from_endpoints(px_pin[keep], pin), lengths[keep],
                    widths[keep], nfa[keep], pin, mode)


def _from_covering_pinhole(lines: np.ndarray, intr: Intrinsics, pin: Intrinsics, cover: Intrinsics):
    """LSD segments (N, 4) detected in the covering pinhole image back in the recorded (distorted) image
    and in ``pin``: (px, px_pin, inside) for the segments whose endpoints and midpoint lie in the recorded
    image (the others come from the replicated border); px, px_pin hold only those."""
    px_pin = lines - np.tile([cover.cx - pin.cx, cover.cy - pin.cy], 2)
    px = intr.distort_normalized((px_pin.reshape(-1, 2) - [pin.cx, pin.cy]) / [pin.fx, pin.fy])
    px = (px * [intr.fx, intr.fy] + [intr.cx, intr.cy]).reshape(-1, 4)
    mid = 0.5 * (px_pin[:, :2] + px_pin[:, 2:])
    mid = intr.distort_normalized((mid - [pin.cx, pin.cy]) / [pin.fx, pin.fy]) * [intr.fx, intr.fy]
    mid += [intr.cx, intr.cy]
    pts = np.stack([px[:, :2], px[:, 2:], mid], axis=1)
    inside = np.all((pts[..., 0] >= 1) & (pts[..., 0] <= intr.width - 2) & (pts[..., 1] >= 1)
                    & (pts[..., 1] <= intr.height - 2), axis=1)
    return px[inside], px_pin[inside], inside
