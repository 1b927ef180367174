"""Camera intrinsics and projection (OpenCV conventions).

Camera frame: x right, y down, z forward (metres). Pixel (0, 0)'s centre is at (0.0, 0.0), as in
OpenCV. Poses are camera-to-world ``T_wc``. Distortion models: ``none``, ``opencv``
(k1, k2, p1, p2[, k3[, k4, k5, k6]]) and ``fisheye`` (OpenCV's equidistant k1..k4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .compat import undistort_points
from .errors import InputError

MODELS = ("none", "opencv", "fisheye")


MAX_IMAGE_PX = 1 << 16  # width/height beyond this are not a camera (cv2 images stop near here too)
MAX_FOCAL_PX = 1e7


def _check_range(intr) -> None:
    """Finite, plausible values, each error naming its field (NaN, inf, 1e400 and huge integers rejected)."""
    for name in ("width", "height"):
        v = getattr(intr, name)
        if not isinstance(v, int | np.integer) or not 0 < v <= MAX_IMAGE_PX:
            raise InputError(f"intrinsics: {name} must be a whole number of pixels in 1..{MAX_IMAGE_PX}, "
                             f"got {v!r}")
    for name in ("fx", "fy", "cx", "cy"):
        v = getattr(intr, name)
        try:
            ok = math.isfinite(float(v))
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise InputError(f"intrinsics: {name} must be a finite number, got {v!r}")
    for name in ("fx", "fy"):
        if not 0 < float(getattr(intr, name)) <= MAX_FOCAL_PX:
            raise InputError(f"intrinsics: {name} must be in (0, {MAX_FOCAL_PX:g}] px, "
                             f"got {getattr(intr, name)!r}")
    for name, size in (("cx", intr.width), ("cy", intr.height)):
        if abs(float(getattr(intr, name))) > 10 * size:
            raise InputError(f"intrinsics: {name} = {getattr(intr, name)!r} px is far outside the image "
                             f"({size} px)")
    for k, c in enumerate(intr.coeffs):
        try:
            ok = math.isfinite(float(c)) and abs(float(c)) <= 1e6
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise InputError(f"intrinsics: distortion coeffs[{k}] must be a finite number (|c| <= 1e6), "
                             f"got {c!r}")


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "none"
    coeffs: tuple[float, ...] = field(default=())

    def __post_init__(self):
        if self.model not in MODELS:
            raise InputError(f"distortion model must be one of {MODELS}, not {self.model!r}")
        _check_range(self)
        if self.width <= 0 or self.height <= 0 or self.fx <= 0 or self.fy <= 0:
            raise InputError(f"intrinsics need positive width, height, fx, fy; got {self}")
        n = len(self.coeffs)
        if self.model == "fisheye" and n != 4:
            raise InputError(f"the fisheye model takes 4 coefficients (k1..k4), got {n}")
        if self.model == "opencv" and n not in (4, 5, 8, 12, 14):
            raise InputError(f"the opencv model takes 4, 5, 8, 12 or 14 coefficients, got {n}")
        object.__setattr__(self, "coeffs", tuple(float(c) for c in self.coeffs))

    # --- construction -------------------------------------------------------------------------
    @classmethod
    def from_K(cls, K, width: int, height: int, model: str = "none", coeffs=()) -> Intrinsics:
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise InputError(f"K must be 3x3, got shape {K.shape}")
        return cls(int(width), int(height), K[0, 0], K[1, 1], K[0, 2], K[1, 2], model, tuple(coeffs))

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float | None = None, vfov_deg: float | None = None,
                 dfov_deg: float | None = None, model: str = "none", coeffs=()) -> Intrinsics:
        """Square-pixel pinhole from one field of view (horizontal preferred, then vertical, diagonal).

        The principal point is the image centre, (width - 1) / 2, (height - 1) / 2.
        """
        if hfov_deg is not None:
            f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        elif vfov_deg is not None:
            f = (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
        elif dfov_deg is not None:
            f = (math.hypot(width, height) / 2.0) / math.tan(math.radians(dfov_deg) / 2.0)
        else:
            raise InputError("from_fov needs hfov_deg, vfov_deg or dfov_deg")
        return cls(int(width), int(height), f, f, (width - 1) / 2.0, (height - 1) / 2.0, model, tuple(coeffs))

    @classmethod
    def realsense_d435i_color(cls) -> Intrinsics:
        """Nominal Intel RealSense D435i colour stream at 640x480 (factory units vary by ~1%).

        The colour sensor's 69 deg HFOV is for 16:9; the 4:3 640x480 mode crops it to fx ~ 615 px. The
        device reports a Brown-Conrady model with zero coefficients, so no distortion here.
        """
        return cls(640, 480, 615.0, 615.0, 320.0, 240.0)

    # --- views --------------------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        return np.asarray(self.coeffs, dtype=np.float64)

    @property
    def has_distortion(self) -> bool:
        return self.model != "none" and any(c != 0.0 for c in self.coeffs)

    def fov_deg(self) -> tuple[float, float, float]:
        """Pinhole (horizontal, vertical, diagonal) fields of view in degrees about the image centre."""
        h = 2 * math.degrees(math.atan(self.width / 2.0 / self.fx))
        v = 2 * math.degrees(math.atan(self.height / 2.0 / self.fy))
        dx, dy = self.width / 2.0 / self.fx, self.height / 2.0 / self.fy
        d = 2 * math.degrees(math.atan(math.hypot(dx, dy)))
        return h, v, d

    def pinhole(self) -> Intrinsics:
        return replace(self, model="none", coeffs=())

    def scaled(self, factor: float) -> Intrinsics:
        """The same camera at ``factor`` times the resolution (pixel-centre convention kept)."""
        w, h = round(self.width * factor), round(self.height * factor)
        sx, sy = w / self.width, h / self.height
        return replace(self, width=w, height=h, fx=self.fx * sx, fy=self.fy * sy,
                       cx=(self.cx + 0.5) * sx - 0.5, cy=(self.cy + 0.5) * sy - 0.5)

    # --- projection ---------------------------------------------------------------------------
    def project(self, points_cam) -> tuple[np.ndarray, np.ndarray]:
        """Project Nx3 camera-frame points to Nx2 pixels (with distortion); also return z > 0."""
        P = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        z = P[:, 2]
        in_front = z > 1e-9
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = P[:, :2] / z[:, None]
        xd = self.distort_normalized(xn)
        return np.column_stack([self.fx * xd[:, 0] + self.cx, self.fy * xd[:, 1] + self.cy]), in_front

    def project_world(self, T_wc: np.ndarray, points_world) -> tuple[np.ndarray, np.ndarray]:
        """Project Nx3 world points seen by a camera at pose ``T_wc``."""
        P = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
        R, t = T_wc[:3, :3], T_wc[:3, 3]
        return self.project((P - t) @ R)

    def distort_normalized(self, xn: np.ndarray) -> np.ndarray:
        """Apply the distortion model to Nx2 normalized (pinhole) coordinates."""
        if not self.has_distortion:
            return xn
        x, y = xn[:, 0], xn[:, 1]
        r2 = x * x + y * y
        c = self.coeffs
        if self.model == "fisheye":
            r = np.sqrt(r2)
            th = np.arctan(r)
            th2 = th * th
            thd = th * (1 + c[0] * th2 + c[1] * th2**2 + c[2] * th2**3 + c[3] * th2**4)
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.where(r > 1e-12, thd / r, 1.0)
            return xn * s[:, None]
        k = list(c) + [0.0] * (14 - len(c))
        k1, k2, p1, p2, k3, k4, k5, k6 = k[:8]
        radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + k[8] * r2 + k[9] * r2**2
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + k[10] * r2 + k[11] * r2**2
        return np.column_stack([xd, yd])

    def undistort_normalized(self, px) -> np.ndarray:
        """Nx2 distorted pixels to Nx2 normalized pinhole coordinates (x/z, y/z), via cv2."""
        import cv2

        px = np.asarray(px, dtype=np.float64).reshape(-1, 1, 2)
        if not self.has_distortion:
            out = (px.reshape(-1, 2) - [self.cx, self.cy]) / [self.fx, self.fy]
            return out
        if self.model == "fisheye":
            out = cv2.fisheye.undistortPoints(px, self.K, self.dist)
        else:
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
            out = undistort_points(px, self.K, self.dist, crit)
        return out.reshape(-1, 2)

    def undistort_px(self, px, target: Intrinsics | None = None) -> np.ndarray:
        """Distorted pixels to pixels of the pinhole camera ``target`` (default: this one's pinhole)."""
        t = target or self
        xn = self.undistort_normalized(px)
        return np.column_stack([t.fx * xn[:, 0] + t.cx, t.fy * xn[:, 1] + t.cy])

    def rays(self, px) -> np.ndarray:
        """Unit ray directions in the camera frame through Nx2 (distorted) pixels."""
        xn = self.undistort_normalized(px)
        d = np.column_stack([xn, np.ones(len(xn))])
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def back_project(self, px, depth) -> np.ndarray:
        """Camera-frame points at z = ``depth`` (metres) through Nx2 pixels."""
        xn = self.undistort_normalized(px)
        z = np.broadcast_to(np.asarray(depth, dtype=np.float64), (len(xn),))
        return np.column_stack([xn * z[:, None], z])

    def pixel_grid(self) -> np.ndarray:
        """(H*W)x2 pixel centres, row-major."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        return np.column_stack([u.ravel(), v.ravel()])

    def distortion_remap(self, pinhole: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
        """cv2.remap maps that turn an image of the pinhole camera ``pinhole`` into this camera's image.

        Render (or capture) an undistorted, slightly wider view with ``pinhole`` and remap it with these
        maps to get the distorted image this camera would record.
        """
        src = self.undistort_px(self.pixel_grid(), pinhole).astype(np.float32)
        return (src[:, 0].reshape(self.height, self.width), src[:, 1].reshape(self.height, self.width))

    def covering_pinhole(self, margin_px: int = 4) -> Intrinsics:
        """A pinhole camera with this one's focal lengths whose image covers every pixel of this one."""
        if not self.has_distortion:
            return self.pinhole()
        w, h = self.width, self.height
        border = np.concatenate([
            np.column_stack([np.arange(w), np.zeros(w)]), np.column_stack([np.arange(w), np.full(w, h - 1)]),
            np.column_stack([np.zeros(h), np.arange(h)]), np.column_stack([np.full(h, w - 1), np.arange(h)]),
        ]).astype(np.float64)
        u = self.undistort_px(border)
        left = max(0.0, -u[:, 0].min()) + margin_px
        top = max(0.0, -u[:, 1].min()) + margin_px
        right = max(0.0, u[:, 0].max() - (w - 1)) + margin_px
        bottom = max(0.0, u[:, 1].max() - (h - 1)) + margin_px
        W, H = int(math.ceil(w + left + right)), int(math.ceil(h + top + bottom))
        return Intrinsics(W, H, self.fx, self.fy, self.cx + left, self.cy + top)


def fov_consistency(width: int, height: int, hfov_deg: float | None, vfov_deg: float | None,
                    dfov_deg: float | None) -> dict:
    """How well stated fields of view agree for a square-pixel pinhole: focal implied by each and the
    other FOVs that the horizontal one implies (degrees, pixels)."""
    out: dict = {"width": width, "height": height}
    implied = {}
    if hfov_deg is not None:
        implied["hfov"] = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    if vfov_deg is not None:
        implied["vfov"] = (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
    if dfov_deg is not None:
        implied["dfov"] = (math.hypot(width, height) / 2.0) / math.tan(math.radians(dfov_deg) / 2.0)
    out["focal_px_implied"] = implied
    if implied:
        ref = next(iter(implied.values()))
        h, v, d = Intrinsics(width, height, ref, ref, width / 2, height / 2).fov_deg()
        out["fov_deg_from_first"] = {"hfov": h, "vfov": v, "dfov": d}
        out["stated_deg"] = {"hfov": hfov_deg, "vfov": vfov_deg, "dfov": dfov_deg}
        out["focal_spread_pct"] = 100.0 * (max(implied.values()) - min(implied.values())) / ref
    return out


def intersect_rays_plane(origins, dirs, plane_point, plane_normal) -> tuple[np.ndarray, np.ndarray]:
    """Intersect rays o + t d with a plane; return Nx3 points and ray parameters t (NaN when parallel
    or behind the origin)."""
    o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(plane_normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((np.asarray(plane_point, dtype=np.float64) - o) @ n) / denom
    t = np.where((np.abs(denom) > 1e-12) & (t > 0), t, np.nan)
    return o + t[:, None] * d, t


def pixel_rays_world(intr: Intrinsics, T_wc: np.ndarray, px) -> tuple[np.ndarray, np.ndarray]:
    """World-frame ray origins and unit directions through Nx2 pixels of a camera at ``T_wc``."""
    d = intr.rays(px) @ T_wc[:3, :3].T
    return np.broadcast_to(T_wc[:3, 3], d.shape).copy(), d
