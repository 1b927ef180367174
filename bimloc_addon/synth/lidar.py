"""VLP-16 scans for synthetic scenes (``lidar.simulate``'s raycast beam pattern) and their PCD files.

Sensor frame (as the Velodyne driver publishes it): x forward, y left, z up, metres. Each scan is taken
from one pose (no motion skew). Range noise is Gaussian (3 cm, 1 sigma), returns outside [0.4, 100] m are
dropped. ``ring`` numbers beams from the lowest (0, -15 deg) to the highest (15, +15 deg), as the ROS
driver does. PCD files are binary with fields x y z intensity ring (F4 F4 F4 F4 U2).
"""

from __future__ import annotations

import numpy as np

from ..fileio import atomic_path
from ..lidar.simulate import VLP16_ELEVATIONS_DEG, simulate_scan
from ..render.raycast import MeshScene

ELEVATIONS_DEG = VLP16_ELEVATIONS_DEG  # ring 0..15
AZIMUTH_STEP_DEG = 0.2
RATE_HZ = 10.0
RANGE_NOISE_M = 0.03
MIN_RANGE_M, MAX_RANGE_M = 0.4, 100.0


def scan(scene: MeshScene, T_ws: np.ndarray, rng: np.random.Generator):
    """One revolution at sensor-to-world pose ``T_ws`` (``lidar.simulate.simulate_scan``, no motion).

    Returns points (K,3) float32 in the sensor frame, intensity (K,) float32 and ring (K,) uint16."""
    pts, _, face = simulate_scan(
        scene,
        T_ws,
        rng,
        range_noise_m=RANGE_NOISE_M,
        azimuth_step_deg=AZIMUTH_STEP_DEG,
        min_range_m=MIN_RANGE_M,
        max_range_m=MAX_RANGE_M,
    )
    r = np.linalg.norm(pts, axis=1)
    elevation = np.degrees(np.arcsin(pts[:, 2] / r))
    ring = np.rint((elevation - ELEVATIONS_DEG[0]) / 2.0).clip(0, len(ELEVATIONS_DEG) - 1).astype(np.uint16)
    d_world = (pts / r[:, None]) @ T_ws[:3, :3].T
    cos_inc = np.abs(np.einsum("ij,ij->i", scene.face_normals[face], d_world))
    intensity = (100.0 * cos_inc / (1.0 + 0.02 * r)).astype(np.float32)
    return pts.astype(np.float32), intensity, ring


def write_pcd(path, points: np.ndarray, intensity: np.ndarray, ring: np.ndarray) -> None:
    """Binary PCD v0.7 with fields x y z intensity ring."""
    n = len(points)
    rec = np.zeros(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2")])
    rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
    rec["intensity"], rec["ring"] = intensity, ring
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity ring\n"
        "SIZE 4 4 4 4 2\nTYPE F F F F U\nCOUNT 1 1 1 1 1\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    with atomic_path(path, suffix=".pcd") as tmp:
        tmp.write_bytes(header.encode("ascii") + rec.tobytes())


def read_pcd(path) -> dict:
    """Read a binary PCD written by ``write_pcd`` (fields x y z intensity ring) into arrays."""
    data = open(path, "rb").read()
    end = data.index(b"DATA binary\n") + len(b"DATA binary\n")
    n = int(next(ln for ln in data[:end].decode().splitlines() if ln.startswith("POINTS")).split()[1])
    rec = np.frombuffer(
        data[end:],
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2")],
        count=n,
    )
    return {
        "points": np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(np.float64),
        "intensity": rec["intensity"].copy(),
        "ring": rec["ring"].copy(),
    }
