"""A simulated Velodyne VLP-16 for tests and benchmarks: raycast the 16-beam pattern into a mesh.

Sensor frame: x forward, y left, z up (the ROS/Velodyne convention); beams at -15..+15 deg elevation
every 2 deg, azimuth step ``azimuth_step_deg`` (0.2 deg = 10 Hz), ranges 0.4-100 m with Gaussian noise.
With ``motion`` (body-frame twist, rad/s and m/s) the sensor moves during the sweep: each point is
measured from the pose at its firing time, and per-point times (s, relative to the scan timestamp at
the sweep's start) are returned so the sweep can be deskewed.
"""

from __future__ import annotations

import numpy as np

from ..render.raycast import MeshScene

VLP16_ELEVATIONS_DEG = np.arange(-15.0, 16.0, 2.0)


def beam_directions(azimuth_step_deg: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (N, 3) in the sensor frame and each ray's azimuth fraction of the sweep [0, 1)."""
    az = np.deg2rad(np.arange(0.0, 360.0, azimuth_step_deg))
    el = np.deg2rad(VLP16_ELEVATIONS_DEG)
    A, E = np.meshgrid(az, el, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    return d, np.repeat(np.arange(len(az)) / len(az), len(el))


def simulate_scan(scene: MeshScene, T_ws: np.ndarray, rng: np.random.Generator, range_noise_m: float = 0.03,
                  azimuth_step_deg: float = 0.2, sweep_s: float = 0.1, motion=None,
                  min_range_m: float = 0.4, max_range_m: float = 100.0):
    """One sweep at pose ``T_ws`` (sensor-to-world at the sweep's start). Returns (points (N, 3), times (N,) s
    since the sweep's start, face (N,) the triangle each point hit).

    Without ``motion`` points are in the sensor frame of ``T_ws``; with ``motion`` = (omega, v) each point
    is in the frame of the pose at its own firing time (as a real spinning sensor reports them).
    """
    dirs, frac = beam_directions(azimuth_step_deg)
    times = frac * sweep_s
    if motion is None:
        poses_R = np.broadcast_to(T_ws[:3, :3], (len(dirs), 3, 3))
        origins = np.broadcast_to(T_ws[:3, 3], dirs.shape)
    else:
        omega, v = (np.asarray(m, dtype=np.float64) for m in motion)
        from scipy.spatial.transform import Rotation

        dR = Rotation.from_rotvec(times[:, None] * omega[None, :]).as_matrix()
        poses_R = T_ws[:3, :3][None] @ dR
        origins = T_ws[:3, 3] + (times[:, None] * v[None, :]) @ T_ws[:3, :3].T
    d_world = np.einsum("nij,nj->ni", poses_R, dirs)
    t, face = scene.cast(origins, d_world)
    r = t + rng.normal(0.0, range_noise_m, len(t))
    ok = (face >= 0) & (t > min_range_m) & (t < max_range_m)
    points = dirs[ok] * r[ok, None]
    return points, times[ok], face[ok]
