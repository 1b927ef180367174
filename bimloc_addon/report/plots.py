"""PNG plots drawn with cv2/numpy (matplotlib is not a runtime dependency of the extension).

Every function returns a BGR uint8 image. Axes get "nice" tick values; colours are BGR tuples.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

PALETTE = [
    (180, 119, 31),
    (14, 127, 255),
    (44, 160, 44),
    (40, 39, 214),
    (189, 103, 148),
    (75, 86, 140),
    (194, 119, 227),
    (127, 127, 127),
]
FONT = cv2.FONT_HERSHEY_SIMPLEX
MARGIN = (70, 20, 40, 50)  # left, right, top, bottom (px)


def nice_ticks(lo: float, hi: float, count: int = 6) -> np.ndarray:
    """Round tick values covering [lo, hi] (1, 2, 5 x 10^k steps)."""
    if not np.isfinite(lo) or not np.isfinite(hi):
        return np.array([0.0, 1.0])
    if hi <= lo:
        hi = lo + (abs(lo) if lo else 1.0)
    raw = (hi - lo) / max(count - 1, 1)
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first, last = math.floor(lo / step + 1e-9), math.ceil(hi / step - 1e-9)
    return np.arange(first, max(last, first + 1) + 1) * step


def _label(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.2e}"


class Axes:
    """A plot area mapping data coordinates to pixels (y up), with ticks, labels and a legend."""

    def __init__(self, xlim, ylim, size=(800, 400), title="", xlabel="", ylabel="", equal=False):
        self.xt, self.yt = nice_ticks(*xlim), nice_ticks(*ylim)
        self.x0, self.x1 = float(self.xt[0]), float(self.xt[-1])
        self.y0, self.y1 = float(self.yt[0]), float(self.yt[-1])
        left, right, top, bottom = MARGIN
        self.w, self.h = size
        if equal:  # same metres per pixel on both axes: the image shrinks to the data's aspect
            s = min((self.w - left - right) / (self.x1 - self.x0),
                    (self.h - top - bottom) / (self.y1 - self.y0))
            self.w = max(int(s * (self.x1 - self.x0)) + left + right, 320)
            self.h = int(s * (self.y1 - self.y0)) + top + bottom
        self.img = np.full((self.h, self.w, 3), 255, np.uint8)
        self.px0, self.py0, self.py1 = left, self.h - bottom, top
        self.px1 = left + int(s * (self.x1 - self.x0)) if equal else self.w - right
        self._legend = []
        self._frame(title, xlabel, ylabel)

    def to_px(self, x, y) -> np.ndarray:
        x, y = np.asarray(x, float), np.asarray(y, float)
        u = self.px0 + (x - self.x0) / (self.x1 - self.x0) * (self.px1 - self.px0)
        v = self.py0 - (y - self.y0) / (self.y1 - self.y0) * (self.py0 - self.py1)
        return np.stack([u, v], axis=-1)

    def _frame(self, title, xlabel, ylabel):
        img = self.img
        for x in self.xt:
            u = int(round(self.to_px(x, self.y0)[0]))
            cv2.line(img, (u, self.py0), (u, self.py1), (235, 235, 235), 1)
            cv2.putText(img, _label(x), (u - 12, self.py0 + 16), FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
        for y in self.yt:
            v = int(round(self.to_px(self.x0, y)[1]))
            cv2.line(img, (self.px0, v), (self.px1, v), (235, 235, 235), 1)
            cv2.putText(img, _label(y), (4, v + 4), FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
        cv2.rectangle(img, (self.px0, self.py1), (self.px1, self.py0), (90, 90, 90), 1)
        cv2.putText(img, title, (self.px0, 24), FONT, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(
            img,
            xlabel,
            ((self.px0 + self.px1) // 2 - 4 * len(xlabel), self.h - 10),
            FONT,
            0.45,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
        cv2.putText(img, ylabel, (4, self.py1 - 8), FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)

    def line(self, x, y, colour, label="", thickness=2):
        pts = self.to_px(x, y)
        ok = np.all(np.isfinite(pts), axis=1)
        if ok.sum() >= 2:
            cv2.polylines(
                self.img, [np.round(pts[ok]).astype(np.int32)], False, colour, thickness, cv2.LINE_AA
            )
        elif ok.sum() == 1:
            cv2.circle(self.img, tuple(np.round(pts[ok][0]).astype(int)), 3, colour, -1, cv2.LINE_AA)
        if label:
            self._legend.append((label, colour))

    def points(self, x, y, colours, radius=4, label=""):
        for (u, v), c in zip(self.to_px(x, y), colours, strict=True):
            if np.isfinite(u) and np.isfinite(v):
                cv2.circle(
                    self.img,
                    (int(round(u)), int(round(v))),
                    radius,
                    tuple(int(k) for k in c),
                    -1,
                    cv2.LINE_AA,
                )
        if label:
            self._legend.append((label, tuple(int(k) for k in colours[0]) if len(colours) else (0, 0, 0)))

    def render(self) -> np.ndarray:
        if self._legend:
            cv2.rectangle(self.img, (self.px1 - 155, self.py1 + 2), (self.px1 - 2, self.py1 + 6 + 16 *
                          len(self._legend)), (255, 255, 255), -1)
        for i, (label, colour) in enumerate(self._legend):
            y = self.py1 + 14 + 16 * i
            cv2.line(self.img, (self.px1 - 150, y - 4), (self.px1 - 130, y - 4), colour, 3)
            cv2.putText(self.img, label[:22], (self.px1 - 125, y), FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        return self.img


def _padded(lim: tuple[float, float], fraction: float = 0.05) -> tuple[float, float]:
    pad = fraction * max(lim[1] - lim[0], 1e-9)
    return lim[0] - pad, lim[1] + pad


def _limits(arrays) -> tuple[float, float]:
    vals = np.concatenate([np.asarray(a, float).ravel() for a in arrays]) if arrays else np.zeros(1)
    vals = vals[np.isfinite(vals)]
    return (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)


def line_plot(series, title="", xlabel="", ylabel="", size=(800, 360), y_from_zero=True) -> np.ndarray:
    """``series``: list of (label, x, y). Lines in palette order."""
    xlim = _limits([s[1] for s in series])
    lo, hi = _limits([s[2] for s in series])
    ax = Axes(xlim, (min(0.0, lo) if y_from_zero else lo, hi), size, title, xlabel, ylabel)
    for i, (label, x, y) in enumerate(series):
        ax.line(x, y, PALETTE[i % len(PALETTE)], label)
    return ax.render()


def bar_plot(labels, values, title="", xlabel="", size=(800, None)) -> np.ndarray:
    """Horizontal bars, one per label, with the value written at the end."""
    values = np.asarray(values, float)
    h = size[1] or 60 + 28 * len(labels)
    img = np.full((h, size[0], 3), 255, np.uint8)
    left, top, right = 190, 40, 90
    vmax = float(values.max()) if values.size and values.max() > 0 else 1.0
    cv2.putText(img, title, (10, 24), FONT, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (label, v) in enumerate(zip(labels, values, strict=True)):
        y = top + 28 * i
        width = int((size[0] - left - right) * v / vmax)
        cv2.rectangle(img, (left, y), (left + max(width, 1), y + 18), PALETTE[i % len(PALETTE)], -1)
        cv2.putText(img, str(label)[:26], (10, y + 14), FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(
            img, f"{v:.2f} {xlabel}", (left + width + 6, y + 14), FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA
        )
    return img


def xy_plot(series, title="", size=(800, 600), point_series=()) -> np.ndarray:
    """Top view (x right, y up, metres, equal scale): ``series`` of (label, Nx2) as lines and
    ``point_series`` of (label, Nx2, BGR colours) as dots."""
    xs = [s[1][:, 0] for s in series] + [p[1][:, 0] for p in point_series]
    ys = [s[1][:, 1] for s in series] + [p[1][:, 1] for p in point_series]
    ax = Axes(_padded(_limits(xs)), _padded(_limits(ys)), size, title, "x (m)", "y (m)", equal=True)
    for i, (label, xy) in enumerate(series):
        ax.line(xy[:, 0], xy[:, 1], PALETTE[i % len(PALETTE)], label)
    for label, xy, colours in point_series:
        ax.points(xy[:, 0], xy[:, 1], colours, label=label)
    return ax.render()


def error_colours(errors, good: float, bad: float) -> np.ndarray:
    """BGR colour per error: green at ``good`` or below through yellow to red at ``bad`` or above."""
    t = np.clip((np.asarray(errors, float) - good) / max(bad - good, 1e-12), 0.0, 1.0)
    r, g = np.minimum(1.0, 2.0 * t), np.minimum(1.0, 2.0 * (1.0 - t))
    return np.round(np.stack([np.zeros_like(t), g, r], axis=-1) * 255).astype(np.uint8)


def composite(photo: np.ndarray, render: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """The photo over the BIM render (resized to the photo), ``alpha`` = photo weight."""
    if render.shape[:2] != photo.shape[:2]:
        render = cv2.resize(render, (photo.shape[1], photo.shape[0]), interpolation=cv2.INTER_AREA)
    if render.ndim == 2:
        render = cv2.cvtColor(render, cv2.COLOR_GRAY2BGR)
    if photo.ndim == 2:
        photo = cv2.cvtColor(photo, cv2.COLOR_GRAY2BGR)
    return cv2.addWeighted(photo[:, :, :3], alpha, render[:, :, :3], 1.0 - alpha, 0.0)
