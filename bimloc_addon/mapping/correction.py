"""Correction models fitted on surveyed floor points: estimated (x, y) -> true (x, y), BIM frame metres.

- ``none``: the identity (the mapping is trusted as it is).
- ``linear``: the digital-twin paper's per-axis linear regression, x' = a_x x + b_x and y' = a_y y + b_y,
  with R^2 of each axis' fit (true on estimated).
- ``homography``: a planar homography (cv2.findHomography, least squares), which absorbs a wrong camera
  tilt, height or heading on a flat floor exactly.

:func:`select_correction` scores each by leave-one-out (or k-fold) cross-validated mean position error
and picks the lowest; the identity wins unless a model really generalises.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError

MODELS = ("none", "linear", "homography")


@dataclass
class Correction:
    model: str = "none"
    params: dict = field(default_factory=dict)
    cv_error_m: dict = field(default_factory=dict)  # model -> cross-validated mean error (m)
    fit_error_m: float = float("nan")  # mean error of the chosen model on the points it was fitted to
    n_points: int = 0

    def apply(self, xy) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if self.model == "none":
            return xy.copy()
        if self.model == "linear":
            p = self.params
            return np.column_stack([p["a_x"] * xy[:, 0] + p["b_x"], p["a_y"] * xy[:, 1] + p["b_y"]])
        if self.model == "homography":
            H = np.asarray(self.params["H"])
            q = np.column_stack([xy, np.ones(len(xy))]) @ H.T
            return q[:, :2] / q[:, 2:3]
        raise InputError(f"unknown correction model {self.model!r} (expected one of {MODELS})")

    def to_dict(self) -> dict:
        return {
            "model": self.model,
            "params": self.params,
            "cv_error_m": self.cv_error_m,
            "fit_error_m": self.fit_error_m,
            "n_points": self.n_points,
        }


def _fit_axis(est: np.ndarray, true: np.ndarray) -> tuple[float, float, float]:
    A = np.column_stack([est, np.ones_like(est)])
    (a, b), *_ = np.linalg.lstsq(A, true, rcond=None)
    res = true - (a * est + b)
    ss_tot = float(((true - true.mean()) ** 2).sum())
    r2 = 1.0 - float((res**2).sum()) / ss_tot if ss_tot > 0 else float("nan")
    return float(a), float(b), r2


def fit_correction(model: str, est_xy, true_xy) -> Correction:
    """Fit one model on (N, 2) estimated and true floor positions."""
    est = np.asarray(est_xy, dtype=np.float64).reshape(-1, 2)
    true = np.asarray(true_xy, dtype=np.float64).reshape(-1, 2)
    if model == "none":
        c = Correction("none")
    elif model == "linear":
        if len(est) < 3:
            raise InputError(f"the linear correction needs at least 3 surveyed points, got {len(est)}")
        ax, bx, r2x = _fit_axis(est[:, 0], true[:, 0])
        ay, by, r2y = _fit_axis(est[:, 1], true[:, 1])
        c = Correction("linear", {"a_x": ax, "b_x": bx, "r2_x": r2x, "a_y": ay, "b_y": by, "r2_y": r2y})
    elif model == "homography":
        import cv2

        if len(est) < 4:
            raise InputError(f"the homography needs at least 4 surveyed points, got {len(est)}")
        H, _ = cv2.findHomography(est.astype(np.float64), true.astype(np.float64), 0)
        if H is None:
            raise InputError(
                "the homography could not be fitted: the surveyed points are degenerate (collinear?)"
            )
        c = Correction("homography", {"H": (H / H[2, 2]).tolist()})
    else:
        raise InputError(f"unknown correction model {model!r} (expected one of {MODELS})")
    c.n_points = len(est)
    c.fit_error_m = float(np.linalg.norm(c.apply(est) - true, axis=1).mean()) if len(est) else float("nan")
    return c


def cross_validated_error(model: str, est_xy, true_xy, folds: int | None = None, seed: int = 0) -> float:
    """Mean held-out position error (m): leave-one-out when ``folds`` is None, else k-fold."""
    est = np.asarray(est_xy, dtype=np.float64).reshape(-1, 2)
    true = np.asarray(true_xy, dtype=np.float64).reshape(-1, 2)
    n = len(est)
    order = np.random.default_rng(seed).permutation(n)
    groups = np.array_split(order, n if folds is None else min(folds, n))
    errs = []
    for held in groups:
        train = np.setdiff1d(order, held)
        try:
            c = fit_correction(model, est[train], true[train])
        except InputError:
            return float("nan")
        errs.append(np.linalg.norm(c.apply(est[held]) - true[held], axis=1))
    return float(np.concatenate(errs).mean())


def select_correction(est_xy, true_xy, models=MODELS, folds: int | None = None) -> Correction:
    """Fit every model, score each by cross-validated error, return the best refitted on all points."""
    scores = {m: cross_validated_error(m, est_xy, true_xy, folds) for m in models}
    usable = {m: e for m, e in scores.items() if np.isfinite(e)}
    if not usable:
        raise InputError(f"no correction model can be fitted on {len(np.atleast_2d(est_xy))} points")
    best = min(usable, key=usable.get)
    c = fit_correction(best, est_xy, true_xy)
    c.cv_error_m = scores
    return c
