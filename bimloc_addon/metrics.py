"""Trajectory error metrics: ATE and RPE as evo (1.38.1) computes them, for use by the CLI, the panel and
the LiDAR localization.

- Association: each pose of the shorter trajectory to the nearest timestamp of the longer one within
  ``max_diff_s`` (evo's default 0.01 s); or by index (KITTI files, which have no timestamps).
- Alignment (Umeyama, on positions) of the estimate to the reference: none, SE(3) (evo ``-a``) or Sim(3)
  (evo ``-as``); the estimate's rotations are rotated, its positions scaled, rotated and moved.
- ATE: translation ``|p_est - p_ref|`` (m) and rotation angle of ``R_est^T R_ref`` (degrees).
- RPE between pose pairs (i, j) of the aligned estimate — consecutive pairs ``delta`` frames apart, or
  where the estimate's travelled path first reaches ``delta`` metres (evo's pairs come from the estimate):
  error ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``; translation ``|t(E)|`` (m), rotation angle of ``R(E)`` (°).
Statistics: max, mean, median, rmse, std (population), min.
"""

from __future__ import annotations

import numpy as np

from .align import similarity_matrix, umeyama
from .errors import InputError
from .formats.trajectory import Trajectory

STAT_KEYS = ("max", "mean", "median", "rmse", "std", "min")
ALIGN_MODES = ("none", "se3", "sim3")


def statistics(errors: np.ndarray) -> dict:
    e = np.asarray(errors, dtype=np.float64)
    if e.size == 0:
        return {k: float("nan") for k in STAT_KEYS}
    return {"max": float(e.max()), "mean": float(e.mean()), "median": float(np.median(e)),
            "rmse": float(np.sqrt(np.mean(e * e))), "std": float(e.std()), "min": float(e.min())}


def _rotation_angles(R: np.ndarray) -> np.ndarray:
    """Angles (radians) of a stack of rotation matrices (N, 3, 3), atan2 form."""
    s = 0.5 * np.linalg.norm(np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0],
                                       R[:, 1, 0] - R[:, 0, 1]], axis=1), axis=1)
    c = (np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0
    return np.arctan2(s, c)


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    """Inverses of a stack of rigid 4x4s as ``[R^T, -R^T t]`` (as evo: files' rotations are not exactly
    orthonormal, so this differs from a general inverse in the 6th digit)."""
    Rt = np.transpose(T[:, :3, :3], (0, 2, 1))
    out = np.zeros_like(T)
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", Rt, T[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def associate(ts_ref: np.ndarray, ts_est: np.ndarray, max_diff_s: float = 0.01,
              offset_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i_ref, i_est) of matched timestamps, as evo's ``associate_trajectories``: each stamp of
    the shorter trajectory to the nearest of the longer one within ``max_diff_s``; ``offset_s`` is added to
    the estimate's stamps."""
    ts_ref = np.asarray(ts_ref, dtype=np.float64)
    ts_est = np.asarray(ts_est, dtype=np.float64) + offset_s
    est_longer = len(ts_est) > len(ts_ref)
    short, long_ = (ts_ref, ts_est) if est_longer else (ts_est, ts_ref)
    i_short, i_long = [], []
    if not np.all(np.diff(long_) >= 0):  # evo's fallback for unsorted stamps: nearest by linear search
        for k, t in enumerate(short):
            diffs = np.abs(long_ - t)
            j = int(np.argmin(diffs))
            if diffs[j] <= max_diff_s:
                i_short.append(k)
                i_long.append(j)
        a, b = np.array(i_short, dtype=int), np.array(i_long, dtype=int)
        return (a, b) if est_longer else (b, a)
    for k, t in enumerate(short):
        if t < long_[0] - max_diff_s or t > long_[-1] + max_diff_s:
            continue
        j = min(int(np.searchsorted(long_, t, side="right")), len(long_) - 1)
        ub = long_[j] - t
        lb = t - long_[j - 1] if j > 0 else np.inf
        if ub <= max_diff_s and ub < lb:
            best = j
        elif lb <= max_diff_s and lb <= ub:
            best = j - 1
        else:
            continue
        i_short.append(k)
        i_long.append(best)
    a, b = np.array(i_short, dtype=int), np.array(i_long, dtype=int)
    return (a, b) if est_longer else (b, a)


def alignment(ref_positions: np.ndarray, est_positions: np.ndarray, mode: str) -> np.ndarray:
    """The 4x4 similarity (scale in the 3x3 part) mapping the estimate onto the reference."""
    if mode not in ALIGN_MODES:
        raise InputError(f"align must be one of {', '.join(ALIGN_MODES)}, not {mode!r}")
    if mode == "none":
        return np.eye(4)
    R, t, s = umeyama(est_positions, ref_positions, with_scale=(mode == "sim3"))
    return similarity_matrix(R, t, s)


def rpe_pairs(poses: np.ndarray, delta: float, delta_unit: str) -> list[tuple[int, int]]:
    """Consecutive pose pairs ``delta`` frames apart, or each time the travelled path reaches ``delta`` m."""
    if delta_unit in ("frames", "f"):
        step = int(delta)
        if step < 1 or step != delta:
            raise InputError(f"delta must be a whole number of frames >= 1, not {delta}")
        ids = np.arange(0, len(poses), step)
        return list(zip(ids[:-1].tolist(), ids[1:].tolist(), strict=True))
    if delta_unit in ("m", "metres", "meters"):
        if delta <= 0:
            raise InputError(f"delta must be > 0 m, not {delta}")
        steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
        ids, path = [0], 0.0
        for i, d in enumerate(steps, start=1):
            path += float(d)
            if path >= delta:
                ids.append(i)
                path = 0.0
        return list(zip(ids[:-1], ids[1:], strict=True))
    raise InputError(f"delta unit must be 'frames' or 'm', not {delta_unit!r}")


def evaluate(ref: Trajectory, est: Trajectory, align: str = "none", delta: float = 1.0,
             delta_unit: str = "frames", max_diff_s: float = 0.01, by_index: bool = False,
             offset_s: float = 0.0) -> dict:
    """ATE and RPE of ``est`` against ``ref`` (see the module docstring). ``by_index`` pairs poses by
    position in the files (KITTI) instead of by timestamp. Returns a JSON-ready dict with ``ate_trans_m``,
    ``ate_rot_deg``, ``rpe_trans_m``, ``rpe_rot_deg`` (each the STAT_KEYS), ``pairs``, ``rpe_pairs``,
    ``matched_timestamps`` ([t_ref, t_est] per pair) and ``align`` ({"mode", "matrix", "scale"})."""
    if by_index:
        if len(ref) != len(est):
            raise InputError(f"pairing by line needs equally long trajectories: reference has {len(ref)} "
                             f"poses, estimate {len(est)}")
        i_ref = i_est = np.arange(len(ref))
    else:
        i_ref, i_est = associate(ref.timestamps, est.timestamps, max_diff_s, offset_s)
    if len(i_ref) == 0:
        raise InputError(f"no matching timestamps between reference and estimate within {max_diff_s} s "
                         f"(reference {ref.timestamps[0]:.3f}..{ref.timestamps[-1]:.3f} s, estimate "
                         f"{est.timestamps[0]:.3f}..{est.timestamps[-1]:.3f} s)")
    if align != "none" and len(i_ref) < 3:
        raise InputError(f"alignment needs at least 3 matched poses, got {len(i_ref)}")
    P_ref = ref.poses[i_ref]
    S = alignment(P_ref[:, :3, 3], est.poses[i_est][:, :3, 3], align)
    P_est = Trajectory(est.timestamps[i_est], est.poses[i_est]).transformed(world=S).poses
    ate_t = np.linalg.norm(P_est[:, :3, 3] - P_ref[:, :3, 3], axis=1)
    ate_r = np.degrees(_rotation_angles(np.transpose(P_est[:, :3, :3], (0, 2, 1)) @ P_ref[:, :3, :3]))
    pairs = rpe_pairs(P_est, delta, delta_unit)
    if pairs:
        i, j = np.array(pairs).T
        rel_ref = _rigid_inverse(P_ref[i]) @ P_ref[j]
        rel_est = _rigid_inverse(P_est[i]) @ P_est[j]
        E = _rigid_inverse(rel_ref) @ rel_est
        rpe_t = np.linalg.norm(E[:, :3, 3], axis=1)
        rpe_r = np.degrees(_rotation_angles(E[:, :3, :3]))
    else:
        rpe_t = rpe_r = np.array([])
    return {
        "ate_trans_m": statistics(ate_t), "ate_rot_deg": statistics(ate_r),
        "rpe_trans_m": statistics(rpe_t), "rpe_rot_deg": statistics(rpe_r),
        "pairs": int(len(i_ref)), "rpe_pairs": len(pairs),
        "rpe_delta": {"value": float(delta), "unit": "frames" if delta_unit in ("frames", "f") else "m"},
        "matched_timestamps": np.column_stack([ref.timestamps[i_ref], est.timestamps[i_est]]).tolist(),
        "align": {"mode": align, "matrix": S.tolist(), "scale": float(np.cbrt(np.linalg.det(S[:3, :3])))},
    }
