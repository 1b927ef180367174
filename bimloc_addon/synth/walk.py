"""A person walking with a hand-held camera: waypoints -> continuous poses; SLAM-like rough poses.

The walk is a list of waypoints (x, y, yaw_deg, label, dwell_s). Between waypoints the camera moves at
``speed_m_s`` and turns at ``turn_deg_s`` on average (whichever takes longer sets the segment's
duration; speed ramps up and down over 20% of it, peaking at 1.25 times the mean), then
stands still for ``dwell_s`` seconds. Heights and angles get a gait bob (about 2 cm, 1 deg) on top of
the mean height and pitch. Poses are camera-to-world, OpenCV axes, BIM frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..transforms import make_pose, pose_from_yaw_pitch_roll, rotvec_to_matrix


@dataclass(frozen=True)
class Waypoint:
    x: float
    y: float
    yaw_deg: float
    label: str = ""  # a degenerate-view kind held during the dwell ("blank_wall", "corner", "clutter")
    dwell_s: float = 0.0


class Walk:
    def __init__(
        self,
        waypoints: list[Waypoint],
        height_m: float = 1.5,
        pitch_deg: float = -4.0,
        speed_m_s: float = 1.0,
        turn_deg_s: float = 45.0,
        seed: int = 0,
        bob: bool = True,
    ):
        self.wp = waypoints
        self.height, self.pitch = height_m, np.radians(pitch_deg)
        rng = np.random.default_rng(seed)
        self.phase = rng.uniform(0, 2 * np.pi, 3) if bob else None
        # segments: (t0, t1, wp_from, wp_to) for moves and (t0, t1, wp, wp) for dwells
        self.segments, t = [], 0.0
        for a, b in zip(waypoints[:-1], waypoints[1:], strict=True):
            if a.dwell_s > 0:
                self.segments.append((t, t + a.dwell_s, a, a))
                t += a.dwell_s
            dyaw = abs(_wrap_deg(b.yaw_deg - a.yaw_deg))
            dur = max(np.hypot(b.x - a.x, b.y - a.y) / speed_m_s, dyaw / turn_deg_s, 0.5)
            self.segments.append((t, t + dur, a, b))
            t += dur
        last = waypoints[-1]
        self.segments.append((t, t + max(last.dwell_s, 0.5), last, last))
        self.duration = t + max(last.dwell_s, 0.5)

    def state(self, t: float):
        """(x, y, yaw_rad, label) at time t (label set during a labelled dwell)."""
        for t0, t1, a, b in self.segments:
            if t <= t1 + 1e-9:
                u = 0.0 if t1 <= t0 else min(max((t - t0) / (t1 - t0), 0.0), 1.0)
                u = _trapezoid(u)
                yaw = np.radians(a.yaw_deg + u * _wrap_deg(b.yaw_deg - a.yaw_deg))
                label = a.label if a is b else ""
                return a.x + u * (b.x - a.x), a.y + u * (b.y - a.y), yaw, label
        last = self.wp[-1]
        return last.x, last.y, np.radians(last.yaw_deg), ""

    def pose(self, t: float, height_m: float | None = None, level: bool = False) -> np.ndarray:
        x, y, yaw, label = self.state(t)
        z = self.height if height_m is None else height_m
        pitch, roll = (0.0, 0.0) if level else (self.pitch, 0.0)
        if self.phase is not None:
            moving = 0.0 if label else 1.0
            step = 2 * np.pi * 1.8 * t
            z += moving * 0.02 * np.sin(step + self.phase[0])
            if not level:
                pitch += np.radians(0.8) * np.sin(step / 2 + self.phase[1])
                roll = np.radians(0.8) * np.sin(step / 2 + self.phase[2])
        return pose_from_yaw_pitch_roll((x, y, z), yaw, pitch, roll)


def _trapezoid(s: float, ramp: float = 0.2) -> float:
    """Fraction of a segment covered at time fraction ``s`` with a trapezoidal speed profile (constant
    acceleration over the first and last ``ramp``; peak speed 1 / (1 - ramp) times the mean)."""
    v = 1.0 / (1.0 - ramp)
    if s < ramp:
        return v * s * s / (2 * ramp)
    if s <= 1.0 - ramp:
        return v * (ramp / 2 + s - ramp)
    return 1.0 - v * (1.0 - s) ** 2 / (2 * ramp)


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def rough_poses(gt: np.ndarray, times: np.ndarray, seed: int, angle_deg=(2.0, 5.0), offset_m=(0.1, 0.3)):
    """SLAM-like rough poses: each gt pose times an error whose angle stays in ``angle_deg`` and whose
    offset stays in ``offset_m``. The error drifts smoothly (random low-frequency sinusoids, periods
    20-60 s) with a little per-frame jitter, as a visual-inertial front end that is not aligned to the
    BIM. Returns (rough (N,4,4), per-frame (angle_deg, offset_m))."""
    rng = np.random.default_rng(seed + 7919)

    def smooth(n_channels):
        periods = rng.uniform(20.0, 60.0, (n_channels, 3))
        phases = rng.uniform(0, 2 * np.pi, (n_channels, 3))
        amps = rng.uniform(0.5, 1.0, (n_channels, 3))
        return np.stack(
            [
                (amps[c] * np.sin(2 * np.pi * times[:, None] / periods[c] + phases[c])).sum(1) / amps[c].sum()
                for c in range(n_channels)
            ],
            axis=1,
        )  # in [-1, 1]

    s = smooth(8)
    jitter = rng.normal(0.0, 0.05, (len(times), 2))
    frac_a = np.clip(0.5 + 0.45 * s[:, 0] + jitter[:, 0], 0.0, 1.0)
    frac_t = np.clip(0.5 + 0.45 * s[:, 1] + jitter[:, 1], 0.0, 1.0)
    ang = np.radians(angle_deg[0] + (angle_deg[1] - angle_deg[0]) * frac_a)
    off = offset_m[0] + (offset_m[1] - offset_m[0]) * frac_t
    axis = s[:, 2:5] + np.array([0.2, 0.2, 1.0])  # mostly yaw drift, as SLAM (gravity fixes roll/pitch)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    direction = s[:, 5:8] + rng.normal(0, 0.05, (len(times), 3))
    direction[:, 2] *= 0.3
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    out = np.empty_like(gt)
    for i, T in enumerate(gt):
        R_err = rotvec_to_matrix(axis[i] * ang[i])
        out[i] = make_pose(R_err @ T[:3, :3], T[:3, 3] + off[i] * direction[i])
    return out, np.column_stack([np.degrees(ang), off])
