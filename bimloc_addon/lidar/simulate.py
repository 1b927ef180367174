"""A simulated Velodyne VLP-16 for tests and benchmarks: raycast the 16-beam pattern into a mesh.

Sensor frame: x forward, y left, z up (the ROS/Velodyne convention); beams at -15..+15 deg elevation
every 2 deg, azimuth step ``azimuth_step_deg`` (0.2 deg = 10 Hz), ranges 0.4-100 m with Gaussian noise.
With ``motion`` (body-frame twist, rad/s and m/s) the sensor moves during the sweep: each point is
measured from the pose at its firing time, and per-point times (s, relative to the scan timestamp at
the sweep's start) are returned so the sweep can be deskewed. The synth scenes' VLP-16
(``synth.lidar``) raycasts with this module too.
"""

from __future__ import annotations

import numpy as np

from ..meshes import box_mesh
from ..render.raycast import MeshScene

VLP16_ELEVATIONS_DEG = np.arange(-15.0, 16.0, 2.0)
OS64_ELEVATIONS_DEG = np.linspace(-16.6, 16.6, 64)  # an Ouster OS1-64-like pattern (2048 azimuths)


def beam_directions(azimuth_step_deg: float = 0.2, elevations_deg=VLP16_ELEVATIONS_DEG
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Unit directions (N, 3) in the sensor frame and each ray's azimuth fraction of the sweep [0, 1)."""
    az = np.deg2rad(np.arange(0.0, 360.0 - 1e-9, azimuth_step_deg))
    el = np.deg2rad(np.asarray(elevations_deg, dtype=np.float64))
    A, E = np.meshgrid(az, el, indexing="ij")
    d = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)
    return d, np.repeat(np.arange(len(az)) / len(az), len(el))


def simulate_scan(scene: MeshScene, T_ws: np.ndarray, rng: np.random.Generator, range_noise_m: float = 0.03,
                  azimuth_step_deg: float = 0.2, sweep_s: float = 0.1, motion=None,
                  min_range_m: float = 0.4, max_range_m: float = 100.0, elevations_deg=VLP16_ELEVATIONS_DEG):
    """One sweep at pose ``T_ws`` (sensor-to-world at the sweep's start). Returns (points (N, 3), times (N,) s
    since the sweep's start, face (N,) the triangle each point hit).

    Without ``motion`` points are in the sensor frame of ``T_ws``; with ``motion`` = (omega, v) each point
    is in the frame of the pose at its own firing time (as a real spinning sensor reports them).
    """
    dirs, frac = beam_directions(azimuth_step_deg, elevations_deg)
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


# --- a small box building with one moved element and clutter (tests, benchmark, demo) --------------
CORRIDOR_LENGTH_M = 24.0
MOVED_COLUMN = "Column 0"
MOVED_OFFSET = np.array([0.7, 0.0, 0.0])


def box_corridor(as_built: bool, length_m: float = CORRIDOR_LENGTH_M):
    """A corridor (y in [0, 2], clear height 3 m) with door gaps every 4 m into rooms, three columns and,
    ``as_built``, column 0 moved by MOVED_OFFSET and a 0.8 x 0.6 x 1 m crate of clutter. Outward-facing
    boxes, 0.2 m walls and slabs. Returns (vertices, faces, face_element, elements) with ``elements``
    {index: (name, ifc_class, guid)}; clutter faces have element -1."""
    parts = [("Floor slab", "IfcSlab", box_mesh((-1, -3.4, -0.2), (length_m + 1, 5.4, 0))),
             ("Ceiling slab", "IfcSlab", box_mesh((-1, -3.4, 3.0), (length_m + 1, 5.4, 3.2)))]
    for side, y0 in (("south", -0.2), ("north", 2.0)):
        for k in range(int(length_m // 4)):
            wall = box_mesh((4.0 * k, y0, 0), (4.0 * k + 3.0, y0 + 0.2, 3.0))
            parts.append((f"Wall {side} {k}", "IfcWall", wall))
    parts += [("Wall west", "IfcWall", box_mesh((-0.2, -3.2, 0), (0, 5.2, 3))),
              ("Wall east", "IfcWall", box_mesh((length_m, -3.2, 0), (length_m + 0.2, 5.2, 3))),
              ("Wall rooms south", "IfcWall", box_mesh((0, -3.2, 0), (length_m, -3.0, 3))),
              ("Wall rooms north", "IfcWall", box_mesh((0, 5.0, 0), (length_m, 5.2, 3)))]
    for k, (x, y) in enumerate(((6.0, 1.6), (14.0, 1.6), (19.0, 0.0))):  # no symmetry for global init
        dx = MOVED_OFFSET if (as_built and k == 0) else np.zeros(3)
        column = box_mesh(np.array((x, y, 0)) + dx, np.array((x + 0.3, y + 0.4, 3.0)) + dx)
        parts.append((f"Column {k}", "IfcColumn", column))
    if as_built:
        parts.append(("clutter", None, box_mesh((10.0, 0.2, 0), (10.8, 0.8, 1.0))))
    verts, faces, owner, elements, n = [], [], [], {}, 0
    for i, (name, ifc_class, (v, f)) in enumerate(parts):
        e = -1 if ifc_class is None else i
        if ifc_class is not None:
            elements[i] = (name, ifc_class, f"BOXCORRIDOR{i:010d}")
        verts.append(v)
        faces.append(f + n)
        owner.append(np.full(len(f), e, dtype=np.int32))
        n += len(v)
    return np.vstack(verts), np.vstack(faces), np.concatenate(owner), elements


def corridor_walk(n: int, rate_hz: float = 10.0, speed_m_s: float = 1.0, start_x: float = 1.0):
    """(timestamps, sensor-to-world poses) of a hand-held walk along the corridor: sway, heading and
    tilt oscillations, sensor at about 1.2 m."""
    from ..transforms import make_pose, rotvec_to_matrix

    ts = np.arange(n) / rate_hz
    poses = [make_pose(rotvec_to_matrix([0.02 * np.sin(t), 0.01, 0.1 * np.cos(0.5 * t)]),
                       [start_x + speed_m_s * t, 1.0 + 0.2 * np.sin(0.5 * t), 1.2 + 0.02 * np.sin(2 * t)])
             for t in ts]
    return ts, np.array(poses)


def simulate_sequence(scene: MeshScene, timestamps, poses, seed: int = 0, motion: bool = False, **kwargs):
    """Scans (lidar.scans.Scan) from poses; with ``motion`` each sweep moves from its pose towards the
    next one and carries per-point times."""
    from ..transforms import invert, matrix_to_rotvec
    from .scans import Scan

    rng = np.random.default_rng(seed)
    out = []
    for k, (t, T) in enumerate(zip(timestamps, poses, strict=True)):
        twist = None
        if motion and len(poses) > 1:
            j = min(k, len(poses) - 2)  # the last sweep keeps the motion before it
            dt = timestamps[j + 1] - timestamps[j]
            D = invert(poses[j]) @ poses[j + 1]
            twist = (matrix_to_rotvec(D[:3, :3]) / dt, D[:3, 3] / dt)
        pts, times, _ = simulate_scan(scene, T, rng, motion=twist, **kwargs)
        out.append(Scan(float(t), pts, f"sim#{k}", times if motion else None))
    return out
