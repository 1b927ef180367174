"""Detection boxes -> object positions on the BIM floor, seen by a fixed, calibrated camera.

For each box (pixel-edge coordinates, see :mod:`bimloc_addon.formats.detections`):

1. The reference point is the bottom centre of the box, minus 0.5 px to OpenCV pixel centres, undistorted
   with the real distortion model (:meth:`Intrinsics.rays`) and cast onto the floor surface. That point
   is where the box puts the FRONT of the object's base, not its centre.
2. The object is an upright cylinder (or cone frustum) of its class footprint (:mod:`.footprints`). Its
   centre starts one radius behind the front point, across the floor line of the image row (the row's
   plane through the camera meets the floor in a line the base circle touches).
3. Gauss-Newton on the centre (x, y) then makes the cylinder's projected box — distortion included — have
   the observed bottom and centre abscissa (the other edge when the image border cuts one side): this
   removes the lean of upright objects off the image centre (their tops project further out), which
   shifts the box centre sideways by tens of pixels.

``error_m`` is the 1-sigma position uncertainty: ``pixel_sigma_px`` of noise on the box's bottom centre
through the local Jacobian, plus ``footprint_sigma`` times the radius for the unknown true footprint.
Boxes whose reference point is outside the image (or whose bottom edge, or both sides, the border cuts)
are ``outside``; boxes whose rays never meet the floor are ``no_floor``; both get NaN positions and are
skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics
from .floor import PlaneFloor
from .footprints import Footprints

OK, OUTSIDE, NO_FLOOR = "ok", "outside", "no_floor"
# Which abscissa of a box is fitted: its centre, or, when the image border cuts one side, the other edge.
CENTRE, RIGHT_EDGE, LEFT_EDGE = 0, 1, 2
CLIP_PX = 0.5  # a box edge this close to the image border is the border, not the object


@dataclass
class Placement:
    positions: np.ndarray  # (N, 3) object centres on the floor, BIM frame metres; NaN where skipped
    error_m: np.ndarray  # (N,) 1-sigma position uncertainty, metres
    status: np.ndarray  # (N,) "ok" | "outside" | "no_floor"
    distance_m: np.ndarray  # (N,) horizontal distance camera -> object, metres
    front: np.ndarray  # (N, 3) where the raw box bottom centre meets the floor (the paper's estimate)

    @property
    def ok(self) -> np.ndarray:
        return self.status == OK


class ObjectMapper:
    """Places boxes of one fixed camera (``intr``, pose ``T_wc``) on ``floor`` (default: plane z = 0)."""

    def __init__(
        self,
        intr: Intrinsics,
        T_wc: np.ndarray,
        floor=None,
        footprints: Footprints | None = None,
        pixel_sigma_px: float = 1.0,
        footprint_sigma: float = 0.2,
        refine: bool = True,
        samples: int = 16,
        iterations: int = 2,
    ):
        self.intr = intr
        self.T_wc = np.asarray(T_wc, dtype=np.float64)
        self.R, self.C = self.T_wc[:3, :3], self.T_wc[:3, 3]
        self.floor = floor if floor is not None else PlaneFloor(0.0)
        self.footprints = footprints or Footprints()
        self.pixel_sigma_px = float(pixel_sigma_px)
        self.footprint_sigma = float(footprint_sigma)
        self.refine = refine
        self.iterations = iterations
        a = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
        self._cos, self._sin = np.cos(a), np.sin(a)

    def place(self, boxes, classes) -> Placement:
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        n = len(boxes)
        x0, y0, x1, y1 = boxes.T
        cx = 0.5 * (x0 + x1)
        status = np.full(n, OK, dtype=object)
        with np.errstate(invalid="ignore"):
            outside = ~(
                np.isfinite(boxes).all(axis=1)
                & (x1 > x0)
                & (y1 > y0)
                & (cx >= 0)
                & (cx <= self.intr.width)
                & (y1 > 0)
                & (y1 < self.intr.height)
            )
        positions = np.full((n, 3), np.nan)
        front = np.full((n, 3), np.nan)
        error = np.full(n, np.nan)
        # A box cut by the image's left or right border: its other side edge and its bottom still fit.
        edge = np.where(x0 <= CLIP_PX, RIGHT_EDGE, CENTRE)
        edge = np.where(x1 >= self.intr.width - CLIP_PX, np.where(edge == RIGHT_EDGE, -1, LEFT_EDGE), edge)
        outside |= edge < 0
        status[outside] = OUTSIDE
        idx = np.flatnonzero(~outside)
        if len(idx):
            obs = np.column_stack([cx[idx], y1[idx]])
            d = self.intr.rays(obs - 0.5) @ self.R.T
            P, normal, hit = self.floor.intersect(np.broadcast_to(self.C, d.shape), d)
            status[idx[~hit]] = NO_FLOOR
            idx, obs, d, P, normal = idx[hit], obs[hit], d[hit], P[hit], normal[hit]
            front[idx] = P
            mode = edge[idx]
            obs[:, 0] = np.choose(mode, [cx[idx], x1[idx], x0[idx]])
            fp = [self.footprints[classes[i]] for i in idx]
            dims = np.array([(f.radius_m, f.height_m, f.top_radius) for f in fp], dtype=np.float64).reshape(
                -1, 3
            )
            centre, err = self._centre(obs, d, P, normal, dims, mode)
            positions[idx], error[idx] = centre, err
        dist = np.hypot(positions[:, 0] - self.C[0], positions[:, 1] - self.C[1])
        return Placement(positions, error, status, dist, front)

    def floor_points(self, pixels) -> np.ndarray:
        """Where rays through pixels (N, 2, OpenCV pixel centres) of points ON the floor meet it (N, 3);
        NaN where they never do."""
        d = self.intr.rays(np.asarray(pixels, dtype=np.float64).reshape(-1, 2)) @ self.R.T
        P, _, hit = self.floor.intersect(np.broadcast_to(self.C, d.shape), d)
        P[~hit] = np.nan
        return P

    # --- internals ----------------------------------------------------------------------------------
    def _centre(self, obs, d, P, normal, dims, mode):
        """Object centres (M, 3) and 1-sigma errors (M,) from the observed (u, bottom) of each box (edge
        px): u is the box centre, or its right / left edge for ``mode`` RIGHT_EDGE / LEFT_EDGE;
        ``dims`` (M, 3): base radius, height, top radius (m)."""
        r = dims[:, 0]
        row_normal = np.cross(self.R[:, 0], d)  # normal of the image row's plane through the camera
        nh = row_normal - np.einsum("ij,ij->i", row_normal, normal)[:, None] * normal
        nh /= np.maximum(np.linalg.norm(nh, axis=1, keepdims=True), 1e-12)
        nh *= np.sign(np.einsum("ij,ij->i", nh, d) + 1e-30)[:, None]  # away from the camera
        xy, z = P[:, :2] + r[:, None] * nh[:, :2], P[:, 2]
        # Chord method: the Jacobian at the start point serves every iteration (it varies slowly).
        g, J = self._predict_with_jacobian(xy, z, dims, mode, 1e-3)
        Jinv = _inv2(J)
        # A clipped box starts up to half its width off: one more chord step.
        for i in range((self.iterations + int(mode.any())) if self.refine else 0):
            if i:
                g = self._predict(xy, z, dims, mode)
            step = np.einsum("mij,mj->mi", Jinv, obs - g)
            step = np.clip(np.where(np.isfinite(step), step, 0.0), -1.0, 1.0)
            xy = xy + step
            if np.abs(step).max(initial=0.0) < 1e-5:  # 0.01 mm: converged
                break
        var = self.pixel_sigma_px**2 * np.einsum("mij,mij->m", Jinv, Jinv) + (self.footprint_sigma * r) ** 2
        return np.column_stack([xy, z]), np.sqrt(var)

    def _predict_with_jacobian(self, xy, z, dims, mode, eps):
        """Predicted box bottom centre (edge px) of cylinders at ``xy`` and its 2x2 Jacobian per object.

        Envelope theorem: an extreme of the projected circle moves, to first order, like the 3D point
        that attains it, so the Jacobian is that of the three extreme points' projections (left, right,
        bottom), by finite differences of ``eps`` metres.
        """
        g, extremes = self._predict(xy, z, dims, mode, extreme_points=True)  # (M, 3, 3)
        m = len(xy)
        p = np.concatenate([extremes, extremes + [eps, 0.0, 0.0], extremes + [0.0, eps, 0.0]], axis=1)
        px, _ = self.intr.project_world(self.T_wc, p.reshape(-1, 3))
        px = px.reshape(m, 3, 3, 2)  # (object, offset, extreme, uv)
        du = px[:, 1:, :, 0] - px[:, :1, :, 0]  # (M, 2 offsets, 3 extremes)
        dv = px[:, 1:, 2, 1] - px[:, :1, 2, 1]  # (M, 2): the bottom point's v
        du_obs = np.choose(mode[:, None], [0.5 * (du[:, :, 0] + du[:, :, 1]), du[:, :, 0], du[:, :, 1]])
        J = np.stack([du_obs, dv], axis=1) / eps
        return g, J

    def _predict(self, xy, z, dims, mode, extreme_points: bool = False):
        """The observed (u, bottom) of each box (M, 2, edge px; u per ``mode``); with ``extreme_points``
        also the world points (M, 3, 3) that give the box's right edge, left edge and bottom."""
        u, v = _cylinder_pixels(self.intr, self.T_wc, xy, z, dims, self._cos, self._sin)
        m, k = len(xy), len(self._cos)
        ext, at = _extreme(np.concatenate([u.reshape(-1, k), -u.reshape(-1, k), v[:, 0]]), with_index=True)
        right, left = ext[: 2 * m].reshape(m, 2), ext[2 * m : 4 * m].reshape(m, 2)
        u_right, u_left = right.max(axis=1), -left.max(axis=1)
        g = np.column_stack([np.choose(mode, [0.5 * (u_right + u_left), u_right, u_left]), ext[4 * m :]])
        if not extreme_points:
            return g
        rows = np.arange(m)
        c_right, c_left = right.argmax(axis=1), left.argmax(axis=1)  # which circle (0 base, 1 top)
        circle = np.column_stack([c_right, c_left, np.zeros(m, dtype=np.int64)])
        index = np.column_stack(
            [
                at[: 2 * m].reshape(m, 2)[rows, c_right],
                at[2 * m : 4 * m].reshape(m, 2)[rows, c_left],
                at[4 * m :],
            ]
        )
        angle = index * (2 * np.pi / k)
        radius = np.where(circle == 0, dims[:, 0:1], dims[:, 2:3])
        height = np.where(circle == 0, 0.0, dims[:, 1:2])
        pts = np.stack(
            [
                xy[:, 0:1] + radius * np.cos(angle),
                xy[:, 1:2] + radius * np.sin(angle),
                np.asarray(z)[:, None] + height,
            ],
            axis=-1,
        )
        return g, pts


def _inv2(J: np.ndarray) -> np.ndarray:
    """Inverses of (M, 2, 2) matrices (closed form; NaN where singular)."""
    a, b, c, d = J[:, 0, 0], J[:, 0, 1], J[:, 1, 0], J[:, 1, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        det = a * d - b * c
        return np.stack([np.stack([d, -b], 1), np.stack([-c, a], 1)], 1) / det[:, None, None]


def _extreme(f: np.ndarray, with_index: bool = False):
    """Maximum over the last axis of samples of a smooth periodic function, refined by a parabola
    through the best sample and its two neighbours (sampling a circle at 16 points then loses < 0.1 mm);
    with ``with_index`` also the fractional sample index where it is attained."""
    shape, k = f.shape[:-1], f.shape[-1]
    f = f.reshape(-1, k)
    rows = np.arange(len(f))
    i = np.argmax(f, axis=1)
    fm, f0, fp = f[rows, (i - 1) % k], f[rows, i], f[rows, (i + 1) % k]
    curv = fm - 2 * f0 + fp
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(curv < 0, 0.5 * (fm - fp) / curv, 0.0)
    value = (f0 - 0.25 * (fm - fp) * off).reshape(shape)
    return (value, (i + off).reshape(shape)) if with_index else value


def _cylinder_pixels(intr, T_wc, xy, z, dims, cos, sin):
    """Pixel-edge u, v (M, 2, K) of K samples on the base (index 0) and top (1) circles of upright
    (possibly tapered) cylinders; ``dims`` (M, 3): base radius, height, top radius (m)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    m = len(xy)
    z = np.broadcast_to(np.asarray(z, dtype=np.float64), (m,))
    radii = np.concatenate([dims[:, 0:1], dims[:, 2:3]], axis=1)[:, :, None]  # (M, 2, 1)
    ring_x = xy[:, 0, None, None] + radii * cos
    ring_y = xy[:, 1, None, None] + radii * sin
    ring_z = np.broadcast_to(
        (z[:, None] + np.column_stack([np.zeros(m), dims[:, 1]]))[:, :, None], ring_x.shape
    )
    pts = np.stack([ring_x, ring_y, ring_z], axis=-1)
    px, _ = intr.project_world(T_wc, pts.reshape(-1, 3))
    px = px.reshape(m, 2, len(cos), 2) + 0.5  # OpenCV pixel centres -> pixel-edge coordinates
    return px[..., 0], px[..., 1]


def footprint_boxes(intr: Intrinsics, T_wc: np.ndarray, xy, z, footprint, samples: int = 720) -> np.ndarray:
    """:func:`cylinder_boxes` of objects with one :class:`~.footprints.Footprint`."""
    return cylinder_boxes(
        intr, T_wc, xy, z, footprint.radius_m, footprint.height_m, samples, footprint.top_radius
    )


def cylinder_boxes(
    intr: Intrinsics, T_wc: np.ndarray, xy, z, radius, height, samples: int = 720, top_radius=None
) -> np.ndarray:
    """Pixel-edge boxes (M, 4) of upright cylinders (centre ``xy`` on the floor at height ``z``; a cone
    frustum when ``top_radius`` differs from ``radius``), as the distorted camera sees them: extremes over
    ``samples`` points of the base and top circles, refined between samples."""
    a = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    m = len(np.asarray(xy).reshape(-1, 2))
    top = radius if top_radius is None else top_radius
    dims = np.column_stack(
        [np.broadcast_to(np.asarray(v, dtype=np.float64), (m,)) for v in (radius, height, top)]
    )
    u, v = _cylinder_pixels(intr, T_wc, xy, z, dims, np.cos(a), np.sin(a))
    return np.column_stack(
        [
            -_extreme(-u).max(axis=1),
            -_extreme(-v).max(axis=1),
            _extreme(u).max(axis=1),
            _extreme(v).max(axis=1),
        ]
    )
