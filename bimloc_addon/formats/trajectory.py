"""TUM trajectories: ``timestamp tx ty tz qx qy qz qw`` per line (seconds, metres, Hamilton quaternion).

A trajectory is (timestamps: (N,), poses: (N, 4, 4) float64). Comment lines start with '#'.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import write_text
from ..transforms import interpolate_pose, make_pose, matrix_to_quat, quat_to_matrix


@dataclass
class Trajectory:
    timestamps: np.ndarray  # (N,) seconds
    poses: np.ndarray  # (N, 4, 4) sensor-to-world

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    def pose_at(self, t: float, tolerance_s: float = 0.02, max_gap_s: float = 0.5):
        """Pose for time ``t``: the nearest within ``tolerance_s``, else interpolated (linear position,
        slerp rotation) between neighbours less than ``max_gap_s`` apart, else None. Returns
        (pose, how) with how in {'nearest', 'interpolated', None}."""
        ts = self.timestamps
        i = int(np.searchsorted(ts, t))
        cands = [j for j in (i - 1, i) if 0 <= j < len(ts)]
        if not cands:
            return None, None
        j = min(cands, key=lambda k: abs(ts[k] - t))
        if abs(ts[j] - t) <= tolerance_s:
            return self.poses[j].copy(), "nearest"
        if 0 < i < len(ts) and ts[i] - ts[i - 1] < max_gap_s:
            a = (t - ts[i - 1]) / (ts[i] - ts[i - 1])
            return interpolate_pose(self.poses[i - 1], self.poses[i], a), "interpolated"
        return None, None


def read_tum(path) -> Trajectory:
    """Read a TUM file; errors name the file and line. Timestamps must be strictly increasing."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: trajectory file does not exist")
    ts, poses = [], []
    with path.open(encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.replace(",", " ").split()
            if len(parts) != 8:
                raise InputError(f"{path}:{lineno}: expected 8 columns 'timestamp tx ty tz qx qy qz qw', "
                                 f"got {len(parts)}")
            try:
                vals = np.array([float(p) for p in parts])
            except ValueError:
                raise InputError(f"{path}:{lineno}: non-numeric field in {s!r}") from None
            if not np.all(np.isfinite(vals)):
                raise InputError(f"{path}:{lineno}: NaN or infinite value in {s!r}")
            q = vals[4:8]
            if not 0.5 < np.linalg.norm(q) < 1.5:
                raise InputError(f"{path}:{lineno}: quaternion norm {np.linalg.norm(q):.3f} is not ~1")
            if ts and vals[0] <= ts[-1]:
                raise InputError(f"{path}:{lineno}: timestamp {vals[0]!r} is not after the previous one "
                                 f"({ts[-1]!r}); timestamps must be sorted and unique")
            ts.append(vals[0])
            poses.append(make_pose(quat_to_matrix(q), vals[1:4]))
    if not ts:
        raise InputError(f"{path}: no poses found")
    return Trajectory(np.array(ts), np.array(poses))


def format_tum_line(t: float, T: np.ndarray) -> str:
    q = matrix_to_quat(T[:3, :3])
    p = T[:3, 3]
    return (f"{t:.6f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} "
            f"{q[0]:.12f} {q[1]:.12f} {q[2]:.12f} {q[3]:.12f}")


def write_tum(path, traj: Trajectory, header: str | None = None) -> None:
    """Write atomically; ``header`` becomes '#' comment lines."""
    lines = [f"# {h}" for h in (header or "").splitlines()]
    lines += [format_tum_line(t, T) for t, T in zip(traj.timestamps, traj.poses, strict=True)]
    write_text(path, "\n".join(lines) + "\n")
