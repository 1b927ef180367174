"""Preset ``corridor``: a hand-held RGB-D camera walking a two-storey corridor building, plus a VLP-16.

Writes the fixed layout (see ``write``). The camera (640x480, OpenCV radial distortion) walks the
ground-floor corridor at ~1.5 m height, turns into a room and into the stair hall, and holds three views
that are degenerate on purpose: a blank wall under 1 m away, a room corner, and a pile of clutter.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bim.model import BimModel, load_model
from ..camera import Intrinsics
from ..formats.intrinsics import intrinsics_to_dict
from ..formats.trajectory import Trajectory, write_tum
from ..progress import no_progress
from ..render.raycast import MeshScene
from ..transforms import axis_rotation, make_pose, rotation_error_rad
from . import building, images, lidar
from .ifc_write import MAP_CONVERSION, PROJECTED_CRS, write_ifc
from .manifest import (
    DEPTH_ENTRY,
    base_manifest,
    model_summary,
    prepare_out,
    rough_poses_entry,
    write_keyframe_manifest,
    write_keyframe_poses,
)
from .scene import as_built, combined, planned_meshes
from .walk import Walk, Waypoint
from .world import World

T0 = 1765500000.0  # first timestamp (s); keyframes every second after it
INTRINSICS = Intrinsics(
    640, 480, 605.0, 605.0, 322.3, 237.8, "opencv", (-0.092, 0.061, 0.0004, -0.0003, -0.012)
)
DEVIATION_OFFSET_M = (0.7, 0.0, 0.0)
SCAN_HEIGHT_M = 1.2
TEXT_SCAN_FILES = ("scans.txt", "scans_gap.txt", "scans_gt.txt", "scans_init.txt")
SCAN_INIT_OFFSET = {"translation_m": [0.15, -0.10, 0.02], "yaw_deg": 2.0}


def _corner_yaw(x, y, cx, cy) -> float:
    return float(np.degrees(np.arctan2(cy - y, cx - x)))


def waypoints(rooms: int) -> list[Waypoint]:
    L = building.length(rooms)
    hall_corner = (L - 4.0 + building.PART_T / 2, building.WIDTH_Y - building.EXT_T / 2)
    tail = [
        Waypoint(L - 3.0, 5.0, 0.0),
        Waypoint(L - 2.0, 3.6, -90.0, "clutter", 1.5),
        Waypoint(L - 2.6, 8.0, _corner_yaw(L - 2.6, 8.0, *hall_corner), "corner", 1.5),
    ]
    if rooms <= 2:
        return [Waypoint(2.8, 5.35, 90.0, "blank_wall", 1.2), Waypoint(4.5, 5.0, 0.0), *tail]
    door = sum(building.door_x(2)) / 2
    room_corner = (8.0 + building.PART_T / 2, building.EXT_T / 2)
    return [
        Waypoint(1.0, 5.0, 0.0),
        Waypoint(door, 5.0, 0.0),
        Waypoint(door, 5.0, -90.0),
        Waypoint(door, 2.2, -90.0),
        Waypoint(door, 2.0, _corner_yaw(door, 2.0, *room_corner), "corner", 1.5),
        Waypoint(door, 2.4, 90.0),
        Waypoint(door, 5.0, 90.0),
        Waypoint(door, 5.0, 0.0),
        Waypoint(14.8, 5.3, 0.0),
        Waypoint(14.8, 5.35, 90.0, "blank_wall", 1.5),
        Waypoint(15.5, 5.0, 0.0),
        *tail,
    ]


def clutter_boxes(rooms: int, rng: np.random.Generator) -> list[dict]:
    """Boxes and a cart that are on site but not in the BIM: a pile in the hall, two in the corridor."""
    L = building.length(rooms)
    out = []
    for k in range(6):  # a 3 x 2 pile on the floor, jittered, then three stacked on top
        sx, sy, sz = rng.uniform(0.5, 0.8), rng.uniform(0.45, 0.7), rng.uniform(0.5, 1.0)
        cx = L - 2.0 + (k % 3 - 1) * 0.85 + rng.uniform(-0.08, 0.08)
        cy = (1.3 if k < 3 else 2.15) + rng.uniform(-0.08, 0.08)
        out.append({"name": f"Clutter box {k}", "center_m": [cx, cy, sz / 2], "size_m": [sx, sy, sz]})
    for k in range(6, 9):
        under = out[k - 3]
        sx, sy = (
            min(rng.uniform(0.4, 0.7), under["size_m"][0]),
            min(rng.uniform(0.4, 0.6), under["size_m"][1]),
        )
        sz = rng.uniform(0.3, 0.6)
        base = under["size_m"][2]
        out.append(
            {
                "name": f"Clutter box {k}",
                "center_m": [under["center_m"][0], under["center_m"][1], base + sz / 2],
                "size_m": [sx, sy, sz],
            }
        )
    x0 = 4.0 * (rooms // 2) + 2.4
    out.append({"name": "Clutter cart", "center_m": [x0, 4.45, 0.45], "size_m": [0.9, 0.5, 0.9]})
    out.append({"name": "Clutter crate", "center_m": [x0 + 1.0, 4.4, 0.3], "size_m": [0.6, 0.4, 0.6]})
    return out


@dataclass
class _World:
    """The building as planned (IFC, loaded back) and as built (the moved column and the clutter)."""

    world: World
    model: BimModel  # read back from model.ifc
    deviations: list[dict]
    as_built_meshes: list[dict]
    raycaster: MeshScene


@dataclass
class _Keyframes:
    """The camera walk and its keyframes (one a second): ground truth, rough poses and file stems."""

    walk: Walk
    times: np.ndarray
    gt: np.ndarray
    labels: list
    rough: np.ndarray
    errors: object
    names: list[str]


def write(
    out: Path,
    seed: int,
    small: bool = False,
    engine: str = "workbench",
    samples: int = 5,
    progress=no_progress,
    cancelled=None,
    render_views=None,
) -> dict:
    """Write the corridor scene into ``out``; returns the manifest. Stages: the world (model.ifc, as
    built), the camera walk, Blender renders, depth, LiDAR scans, the manifest."""
    out = prepare_out(out)
    rooms = 2 if small else 6
    progress(0, 6, "writing model.ifc")
    world = _write_world(out, rooms, small, np.random.default_rng(seed))
    keys = _write_walk(out, rooms, small, seed)
    progress(1, 6, "rendering keyframes with Blender")
    render_info = _render_frames(out, world, keys, rooms, seed, engine, samples, cancelled, render_views,
                                 lambda d, t, m: progress(1, 6, f"rendering keyframe {d}/{t}"))
    progress(2, 6, "depth images")
    keyframes, degenerate = _write_depth(out, world, keys, seed)
    progress(3, 6, "LiDAR scans")
    scan_info, scan_files = _write_scans(
        out, keys.walk, world.raycaster, seed, window_s=(0.0, 4.0) if small else (21.0, 33.0), gap_s=2.0
    )
    progress(5, 6, "manifest")
    manifest = base_manifest("corridor", seed, small)
    manifest.update(_manifest_fields(world, keys, render_info, len(_lights(rooms)), scan_info, keyframes,
                                     degenerate))
    write_keyframe_manifest(out, manifest, keys.names, [*TEXT_SCAN_FILES, *scan_files])
    progress(6, 6, "done")
    return manifest


def _write_world(out: Path, rooms: int, small: bool, rng: np.random.Generator) -> _World:
    """model.ifc of the building, read back; the as-built world: the column moved, clutter added."""
    world = building.corridor_building(rooms, open_door=None if small else 2)
    write_ifc(world, out / "model.ifc", seed_name="corridor-small" if small else "corridor")
    model = load_model(out / "model.ifc")
    kind_by_guid = {p.guid: p.kind for p in world.parts}
    planned = planned_meshes(model, kind_by_guid)
    column = next(p for p in world.parts if p.name == building.moved_column_name())
    clutter = clutter_boxes(rooms, rng)
    deviations = [
        {
            "kind": "moved",
            "guid": column.guid,
            "ifc_class": column.ifc_class,
            "name": column.name,
            "offset_m": list(DEVIATION_OFFSET_M),
            "distance_m": float(np.linalg.norm(DEVIATION_OFFSET_M)),
            "planned_center_m": list(np.mean([np.mean(b, axis=0) for b in column.boxes], axis=0)),
        },
        *[{"kind": "clutter", "not_in_bim": True, **c} for c in clutter],
    ]
    as_built_meshes = as_built(planned, deviations)
    V, F, owner = combined(as_built_meshes)
    return _World(world, model, deviations, as_built_meshes, MeshScene(V, F, owner))


def _write_walk(out: Path, rooms: int, small: bool, seed: int) -> _Keyframes:
    """The camera walk, keyframes every second, rough poses; the pose files, intrinsics and lists."""
    walk = Walk(
        waypoints(rooms),
        height_m=1.5,
        pitch_deg=-4.0,
        speed_m_s=1.2 if small else 1.1,
        turn_deg_s=60.0 if small else 45.0,
        seed=seed,
    )
    rel = np.arange(0.0, walk.duration, 1.0)
    times = T0 + rel
    gt = np.array([walk.pose(t) for t in rel])
    labels = [walk.state(t)[3] for t in rel]
    names = [f"{t:.6f}" for t in times]
    rough, errors = write_keyframe_poses(out, rel, times, gt, INTRINSICS, names, seed)
    return _Keyframes(walk, times, gt, labels, rough, errors, names)


def _render_frames(out: Path, world: _World, keys: _Keyframes, rooms: int, seed: int, engine: str,
                   samples: int, cancelled, render_views, progress) -> dict:
    """The colour keyframes, rendered by Blender (``render_views``) from the as-built world."""
    tmp = Path(tempfile.mkdtemp(prefix="bimloc-synth-"))
    try:
        return images.render_camera_frames(
            world.as_built_meshes,
            INTRINSICS,
            keys.gt,
            [out / "frames" / f"{n}.png" for n in keys.names],
            tmp,
            seed,
            engine=engine,
            samples=samples,
            lights=_lights(rooms),
            ambient=0.12,
            cancelled=cancelled,
            progress=progress,
            render_views=render_views,
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write_depth(out: Path, world: _World, keys: _Keyframes, seed: int) -> tuple[list[dict], list[dict]]:
    """Aligned depth (as-built, distorted camera); the manifest's keyframes and degenerate frames."""
    rays = images.camera_rays(INTRINSICS)
    gt, rough, labels = keys.gt, keys.rough, keys.labels
    degenerate, keyframes = [], []
    for i, (n, T) in enumerate(zip(keys.names, gt, strict=True)):
        z = images.depth_image(world.raycaster, INTRINSICS, T, rays)
        images.write_png(
            out / "depth" / f"{n}.png", images.depth_png_mm(z, np.random.default_rng([seed, i, 23]))
        )
        hit = z > 0
        entry = {
            "timestamp": float(keys.times[i]),
            "rgb": f"frames/{n}.png",
            "depth": f"depth/{n}.png",
            "degenerate": labels[i] or None,
            "median_depth_m": round(float(np.median(z[hit])), 4) if hit.any() else None,
            "rough_error_deg": round(
                float(np.degrees(rotation_error_rad(gt[i][:3, :3], rough[i][:3, :3]))), 4
            ),
            "rough_error_m": round(float(np.linalg.norm(gt[i][:3, 3] - rough[i][:3, 3])), 4),
        }
        keyframes.append(entry)
        if labels[i]:
            degenerate.append(
                {k: entry[k] for k in ("timestamp", "rgb", "median_depth_m")} | {"kind": labels[i]}
            )
    return keyframes, degenerate


def _manifest_fields(world: _World, keys: _Keyframes, render_info: dict, n_lights: int, scan_info: dict,
                     keyframes: list[dict], degenerate: list[dict]) -> dict:
    """The corridor's own manifest entries (after ``base_manifest``)."""
    return {
        "model": model_summary(world.model, world.world),
        "georeference": {
            "ifc_class": "IfcMapConversion",
            "projected_crs": PROJECTED_CRS,
            "map_conversion": MAP_CONVERSION,
        },
        "deviations": world.deviations,
        "camera": {
            "intrinsics": intrinsics_to_dict(INTRINSICS),
            "model": "hand-held RGB-D camera (D435i-like) at ~1.5 m",
            "keyframe_interval_s": 1.0,
            "n_keyframes": len(keys.times),
            "height_m": 1.5,
            "mean_pitch_deg": -4.0,
            "gait_bob": "2 cm vertical, 0.8 deg pitch/roll",
            "rendering": {
                **render_info,
                "renderer": "Blender (bpy)",
                "distortion": images.DISTORTION_NOTE,
                "sensor_noise": images.NOISE_NOTE,
                "lights": n_lights,
            },
        },
        "rough_poses": rough_poses_entry(keys.errors),
        "depth": DEPTH_ENTRY,
        "lidar": scan_info,
        "keyframes": keyframes,
        "degenerate_frames": degenerate,
    }


def _lights(rooms: int) -> list[dict]:
    L = building.length(rooms)
    out = [{"position": [x + 2.0, 5.0, 2.75], "power_w": 90.0} for x in np.arange(0.0, L, 4.0)]
    out += [
        {"position": [4.0 * i + 2.0, y, 2.75], "power_w": 120.0} for i in range(rooms + 1) for y in (2.0, 8.0)
    ]
    return out


def _write_scans(out: Path, walk: Walk, raycaster: MeshScene, seed: int, window_s, gap_s: float):
    """VLP-16 scans at 10 Hz over ``window_s`` (s since the walk's start; the full corridor's window passes
    the moved column and the cart), and the same list with ``gap_s`` seconds in its middle left out."""
    rel = np.arange(window_s[0], min(window_s[1], walk.duration), 1.0 / lidar.RATE_HZ)
    mid = (rel[0] + rel[-1]) / 2
    gap = (mid - gap_s / 2, mid + gap_s / 2)
    times = T0 + rel
    poses = []
    for t in rel:
        x, y, yaw, _ = walk.state(t)
        poses.append(make_pose(axis_rotation("z", yaw), (x, y, SCAN_HEIGHT_M)))
    poses = np.array(poses)
    names = [f"scans/{t:.6f}.pcd" for t in times]
    counts = []
    for i, (T, name) in enumerate(zip(poses, names, strict=True)):
        pts, inten, rg = lidar.scan(raycaster, T, np.random.default_rng([seed, i, 31]))
        lidar.write_pcd(out / name, pts, inten, rg)
        counts.append(len(pts))
    header = "# VLP-16 scans of a BIMLoc synthetic scene (binary PCD, sensor frame)\n# timestamp filename\n"
    from ..fileio import write_text

    write_text(
        out / "scans.txt", header + "".join(f"{t:.6f} {n}\n" for t, n in zip(times, names, strict=True))
    )
    in_gap = (rel >= gap[0] - 1e-9) & (rel < gap[1] - 1e-9)
    write_text(
        out / "scans_gap.txt",
        header.replace("scans", f"scans with a {gap[1] - gap[0]:.0f} s gap", 1)
        + "".join(f"{t:.6f} {n}\n" for t, n, g in zip(times, names, in_gap, strict=True) if not g),
    )
    write_tum(
        out / "scans_gt.txt", Trajectory(times, poses), "ground-truth VLP-16 sensor-to-world poses, BIM frame"
    )
    dT = make_pose(
        axis_rotation("z", np.radians(SCAN_INIT_OFFSET["yaw_deg"])), SCAN_INIT_OFFSET["translation_m"]
    )
    init = poses[0].copy()
    init[:3, :3] = dT[:3, :3] @ init[:3, :3]
    init[:3, 3] += dT[:3, 3]
    write_tum(
        out / "scans_init.txt",
        Trajectory(times[:1], init[None]),
        "initial VLP-16 pose: the first ground-truth pose perturbed (see manifest lidar.init)",
    )
    info = {
        "model": "Velodyne VLP-16",
        "file": "scans.txt",
        "dir": "scans",
        "gt": "scans_gt.txt",
        "rate_hz": lidar.RATE_HZ,
        "n_scans": len(times),
        "elevations_deg": lidar.ELEVATIONS_DEG.tolist(),
        "azimuth_step_deg": lidar.AZIMUTH_STEP_DEG,
        "range_noise_m": lidar.RANGE_NOISE_M,
        "range_m": [lidar.MIN_RANGE_M, lidar.MAX_RANGE_M],
        "height_m": SCAN_HEIGHT_M,
        "sensor_frame": "x forward, y left, z up (Velodyne); level, following the camera walk",
        "pcd_fields": {
            "x y z": "float32 m, sensor frame",
            "intensity": "float32 0..100 (incidence)",
            "ring": "uint16, 0 = lowest beam (-15 deg) .. 15 = highest (+15 deg)",
        },
        "motion_distortion": "none (each scan from one pose)",
        "world": "as-built (deviations and clutter)",
        "points_per_scan": {"min": int(min(counts)), "max": int(max(counts))},
        "init": {
            "file": "scans_init.txt",
            "perturbation": SCAN_INIT_OFFSET,
            "applied_as": "R = Rz(yaw_deg) R_gt, t = t_gt + translation_m",
        },
        "gap_variant": {
            "file": "scans_gap.txt",
            "gap_s": float(gap[1] - gap[0]),
            "missing_first_last": [float(times[in_gap][0]), float(times[in_gap][-1])],
            "n_missing": int(in_gap.sum()),
            "note": "the same scans with those in the gap left out (as after a dropped link)",
        },
    }
    return info, names
