"""A CCTV scene from geometry alone (no rendering), for tests, the benchmark and the demo when no rendered
scene is at hand: the digital-twin paper's camera (1920x1080, HFOV 47 deg, 1.87 m high, pitch -22 deg)
with barrel distortion, its 28 surveyed floor points (7 x 4, 60 cm apart) and people walking as upright
frustums of the default person footprint (:mod:`.footprints`) whose distorted projections, with Gaussian
noise on every edge, are the boxes. Writes the files of a ``synth --preset cctv`` folder: camera.json,
detections_coco.json, objects_gt.csv, floor_points.csv.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..camera import Intrinsics
from ..fileio import write_text
from ..formats.camera_file import FixedCamera, write_camera_file
from ..formats.detections import DetectionSet, FrameDetections, write_coco
from ..transforms import pose_from_yaw_pitch_roll
from .footprints import DEFAULT_FOOTPRINTS
from .place import footprint_boxes

PERSON = DEFAULT_FOOTPRINTS["person"]

DISTORTION = (-0.18, 0.06, 0.0005, -0.0004, 0.0)  # ~60 px of barrel distortion at the corners


def write_geometric_cctv(
    out, seed: int = 0, n_frames: int = 40, n_people: int = 6, noise_px: float = 0.5
) -> dict:
    """Write the scene into ``out``; returns {"camera": FixedCamera, "grid": (28, 2) surveyed points}."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    intr = Intrinsics.from_fov(1920, 1080, 47.0, model="opencv", coeffs=DISTORTION)
    T = pose_from_yaw_pitch_roll([0.0, 0.0, 1.87], 0.0, math.radians(-22.0), 0.0)
    cam = FixedCamera(intr, T, "cctv")
    write_camera_file(out / "camera.json", cam)
    i, j = np.meshgrid(np.arange(7), np.arange(4), indexing="ij")
    grid = np.column_stack([3.0 + 0.6 * i.ravel(), 0.6 * (j.ravel() - 1.5)])
    px, _ = intr.project_world(T, np.column_stack([grid, np.zeros(len(grid))]))
    write_text(
        out / "floor_points.csv",
        "name,u_px,v_px,x,y,z\n"
        + "".join(
            f"p{k},{u:.4f},{v:.4f},{x:.4f},{y:.4f},0\n"
            for k, ((u, v), (x, y)) in enumerate(zip(px, grid, strict=True))
        ),
    )
    start = grid[rng.choice(len(grid), n_people, replace=False)]
    vel = rng.uniform(-0.03, 0.03, start.shape)  # metres per frame
    frames, gt = [], ["frame,track_id,class,x,y,z"]
    for f in range(n_frames):
        xy = start + f * vel
        boxes = footprint_boxes(intr, T, xy, 0.0, PERSON) + rng.normal(0.0, noise_px, (len(xy), 4))
        frames.append(
            FrameDetections(f, boxes, ["person"] * len(xy), None, np.arange(1, len(xy) + 1), f / 25)
        )
        gt += [f"{f},{k + 1},person,{x:.5f},{y:.5f},0" for k, (x, y) in enumerate(xy)]
    write_coco(out / "detections_coco.json", DetectionSet(frames, intr.width, intr.height))
    write_text(out / "objects_gt.csv", "\n".join(gt) + "\n")
    return {"camera": cam, "grid": grid}
