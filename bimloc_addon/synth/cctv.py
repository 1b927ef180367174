"""Preset ``cctv``: the digital-twin paper's fixed camera looking at a hall floor with cones and people.

The camera hangs at 1.87 m, pitched down 22 deg (yaw 0: looking along +X), with the paper's lens: HFOV
47 deg at 1920x1080, square pixels (its stated VFOV 27 deg and DFOV 61 deg do not agree with that; the
manifest records ``camera.fov_consistency``) and mild barrel distortion. 28 surveyed floor points lie on a
60 cm grid, 7 along the view (x = 3.0 .. 6.6 m) by 4 across (y = -0.9 .. 0.9 m), marked on the floor.
Traffic cones stand on three of them; people start on grid points and walk back and forth at 1.0-1.4 m/s,
so detections can be tracked. Frames at 2 Hz; detector boxes are the objects' meshes projected through
the distorted camera (COCO, pixel-edge coordinates).
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bim.model import BimModel, load_model
from ..camera import Intrinsics, fov_consistency
from ..fileio import write_json, write_text
from ..formats.camera_file import FixedCamera, camera_to_dict
from ..formats.detections import DetectionSet, FrameDetections, write_coco
from ..formats.intrinsics import intrinsics_to_dict
from ..progress import no_progress
from ..transforms import pose_from_yaw_pitch_roll
from . import images
from .ifc_write import MAP_CONVERSION, PROJECTED_CRS, write_ifc
from .manifest import base_manifest, file_list, model_summary, prepare_out, write_manifest
from .scene import planned_meshes
from .world import World, box_mesh, cylinder_mesh, merge_meshes

T0 = 1765600000.0
FRAME_RATE_HZ = 2.0
HEIGHT_M, PITCH_DEG, YAW_DEG, ROLL_DEG = 1.87, -22.0, 0.0, 0.0
HFOV_DEG, VFOV_DEG, DFOV_DEG = 47.0, 27.0, 61.0
WIDTH, HEIGHT = 1920, 1080
DISTORTION = (-0.118, 0.094, 0.0002, -0.0004, -0.021)
GRID_X0, GRID_Y0, GRID_STEP, GRID_N_ALONG, GRID_N_ACROSS = 3.0, -0.9, 0.6, 7, 4
CONE_POINTS = ("P05", "P16", "P26")
PEOPLE = (("P10", (4.2, 2.3)), ("P23", (3.0, -1.6)), ("P28", (8.6, -1.9)))  # start point, turning point


def intrinsics(small: bool = False) -> Intrinsics:
    f = (WIDTH / 2.0) / np.tan(np.radians(HFOV_DEG) / 2.0)
    intr = Intrinsics(
        WIDTH, HEIGHT, f, f, (WIDTH - 1) / 2.0 + 3.2, (HEIGHT - 1) / 2.0 - 2.4, "opencv", DISTORTION
    )
    return intr.scaled(0.5) if small else intr


def camera_pose() -> np.ndarray:
    return pose_from_yaw_pitch_roll(
        (0.0, 0.0, HEIGHT_M), np.radians(YAW_DEG), np.radians(PITCH_DEG), np.radians(ROLL_DEG)
    )


def floor_points() -> list[tuple[str, float, float, float]]:
    out = []
    for i in range(GRID_N_ALONG):
        for j in range(GRID_N_ACROSS):
            out.append(
                (f"P{i * GRID_N_ACROSS + j + 1:02d}", GRID_X0 + GRID_STEP * i, GRID_Y0 + GRID_STEP * j, 0.0)
            )
    return out


def hall() -> World:
    """A 16 m x 14 m single-storey hall, 4.5 m clear, with columns, a door and windows."""
    w = World("BIMLoc hall", [("Ground floor", 0.0)])
    x0, x1, y0, y1, h, t = -1.0, 15.0, -7.0, 7.0, 4.5, 0.3
    w.add(
        "IfcSlab",
        "Hall floor slab",
        0,
        "slab",
        [((x0 - t, y0 - t, -0.25), (x1 + t, y1 + t, 0.0))],
        predefined_type="FLOOR",
    )
    w.add(
        "IfcSlab",
        "Hall roof slab",
        0,
        "slab",
        [((x0 - t, y0 - t, h), (x1 + t, y1 + t, h + 0.25))],
        predefined_type="ROOF",
    )
    door = ((x1 - 0.01, -1.0, 0.0), (x1 + t + 0.01, 1.0, 2.4))
    w.add("IfcWall", "Hall wall east", 0, "wall", [((x1, y0 - t, 0.0), (x1 + t, y1 + t, h))], [door])
    w.add(
        "IfcDoor",
        "Hall gate",
        0,
        "door",
        [((x1 + 0.1, -0.99, 0.0), (x1 + 0.16, 0.99, 2.39))],
        predefined_type="GATE",
    )
    w.add("IfcWall", "Hall wall west", 0, "wall", [((x0 - t, y0 - t, 0.0), (x0, y1 + t, h))])
    for side, lo, hi in (("south", y0 - t, y0), ("north", y1, y1 + t)):
        wins = [((x, lo - 0.01, 1.5), (x + 2.0, hi + 0.01, 3.3)) for x in (1.0, 6.0, 11.0)]
        w.add("IfcWall", f"Hall wall {side}", 0, "wall", [((x0, lo, 0.0), (x1, hi, h))], wins)
        for k, (a, b) in enumerate(wins):
            c = (lo + hi) / 2
            w.add(
                "IfcWindow",
                f"Hall window {side} {k}",
                0,
                "window",
                [((a[0], c - 0.04, a[2]), (b[0], c + 0.04, b[2]))],
                predefined_type="WINDOW",
            )
    for x in (4.0, 8.0, 12.0):
        for y in (-4.0, 4.0):
            w.add(
                "IfcColumn",
                f"Hall column {x:.0f} {y:+.0f}",
                0,
                "column",
                [((x - 0.2, y - 0.2, 0.0), (x + 0.2, y + 0.2, h))],
                predefined_type="COLUMN",
            )
    return w


def cone_mesh(x: float, y: float):
    base = box_mesh((x - 0.18, y - 0.18, 0.0), (x + 0.18, y + 0.18, 0.03))
    return merge_meshes([base, cylinder_mesh((x, y), 0.03, 0.7, 0.15, 0.025)])


def person_mesh(x: float, y: float):
    body = cylinder_mesh((x, y), 0.0, 1.5, 0.17, 0.22, segments=16)
    head = cylinder_mesh((x, y), 1.52, 1.76, 0.11, 0.09, segments=12)
    return merge_meshes([body, head])


def person_position(start, turn, speed: float, t: float) -> np.ndarray:
    """Back and forth between ``start`` and ``turn`` at ``speed`` (m/s), at ``start`` when t = 0."""
    a, b = np.asarray(start, dtype=np.float64), np.asarray(turn, dtype=np.float64)
    length = np.linalg.norm(b - a)
    s = (speed * t) % (2 * length)
    s = s if s <= length else 2 * length - s
    return a + (b - a) * s / length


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
    """Write the cctv scene into ``out``; returns the manifest. Stages: the world (model.ifc, floor marks,
    cones), the objects and their frames, Blender renders, the ground-truth files, the manifest."""
    out = prepare_out(out)
    rng = np.random.default_rng(seed)
    intr, T = intrinsics(small), camera_pose()
    progress(0, 4, "writing model.ifc")
    world, model, static, objects = _write_world(out)
    objects += _people(rng)
    frames = _frames(intr, T, objects, 4 if small else 16)
    progress(1, 4, "rendering frames with Blender")
    render_info = _render_frames(out, static, intr, T, frames, seed, engine, samples, cancelled, render_views,
                                 lambda d, n, m: progress(1, 4, f"rendering frame {d}/{n}"))
    progress(2, 4, "ground truth files")
    fov = _write_ground_truth(out, intr, T, frames)
    manifest = base_manifest("cctv", seed, small)
    manifest.update(_manifest_fields(model, world, intr, T, small, fov, render_info, frames, objects))
    written = ["model.ifc", "camera.json", "rgb.txt", "detections_coco.json", "objects_gt.csv",
               "floor_points.csv"]
    manifest["files"] = file_list(out, written + frames.names)
    write_manifest(out, manifest)
    progress(4, 4, "done")
    return manifest


@dataclass
class _Frames:
    """The fixed camera's frames: times, file names, the objects' ground-truth rows, the people's meshes
    per frame and the detection boxes."""

    times: np.ndarray
    names: list[str]
    rows: list[str]
    view_meshes: list[list[dict]]
    detections: list[FrameDetections]


def _write_world(out: Path) -> tuple[World, BimModel, list[dict], list[dict]]:
    """model.ifc of the hall, read back; the meshes Blender renders in every frame (the planned hall, the
    floor marks, the cones) and the cones as objects."""
    world = hall()
    write_ifc(world, out / "model.ifc", seed_name="cctv")
    model = load_model(out / "model.ifc")
    static = planned_meshes(model, {p.guid: p.kind for p in world.parts})
    points = floor_points()
    by_id = {p[0]: p for p in points}
    for pid, x, y, _ in points:  # painted survey marks, 8 cm squares
        v, f = box_mesh((x - 0.04, y - 0.04, 0.0), (x + 0.04, y + 0.04, 0.002))
        static.append({"name": f"Floor mark {pid}", "vertices": v, "faces": f, "material": "marker"})
    objects = []
    for k, pid in enumerate(CONE_POINTS):
        x, y = by_id[pid][1:3]
        v, f = cone_mesh(x, y)
        static.append({"name": f"Cone {k + 1}", "vertices": v, "faces": f, "material": "cone"})
        objects.append(
            {
                "id": f"cone_{k + 1}",
                "class": "traffic cone",
                "track_id": k + 1,
                "motion": "static",
                "start_point": pid,
                "height_m": 0.7,
                "base_m": 0.36,
            }
        )
    return world, model, static, objects


def _people(rng: np.random.Generator) -> list[dict]:
    """The people walking back and forth (speeds drawn from ``rng``)."""
    speeds = rng.uniform(1.0, 1.4, len(PEOPLE))
    return [
        {
            "id": f"person_{k + 1}",
            "class": "person",
            "track_id": len(CONE_POINTS) + k + 1,
            "motion": "walking back and forth",
            "start_point": pid,
            "turn_point_m": list(turn),
            "speed_m_s": float(speed),
            "height_m": 1.76,
            "diameter_m": 0.44,
        }
        for k, ((pid, turn), speed) in enumerate(zip(PEOPLE, speeds, strict=True))
    ]


def _frames(intr: Intrinsics, T: np.ndarray, objects: list[dict], n_frames: int) -> _Frames:
    """Where every object is in each frame: its ground-truth row, its box, a person's mesh."""
    by_id = {p[0]: p for p in floor_points()}
    rel = np.arange(n_frames) / FRAME_RATE_HZ
    times = T0 + rel
    names = [f"frames/{t:.6f}.png" for t in times]
    rows, view_meshes, frames_det = [], [], []
    for fi, t in enumerate(rel):
        extra, boxes, classes, tracks = [], [], [], []
        for obj in objects:
            if obj["class"] == "person":
                x, y = person_position(
                    by_id[obj["start_point"]][1:3], obj["turn_point_m"], obj["speed_m_s"], t
                )
                v, f = person_mesh(x, y)
                extra.append(
                    {"name": f"{obj['id']} frame {fi}", "vertices": v, "faces": f, "material": "person"}
                )
            else:
                x, y = by_id[obj["start_point"]][1:3]
                v, _ = cone_mesh(x, y)
            rows.append(f"{fi},{times[fi]:.6f},{obj['id']},{obj['class']},{x:.6f},{y:.6f},0.000000")
            box = _box(intr, T, v)
            if box is not None:
                boxes.append(box)
                classes.append(obj["class"])
                tracks.append(obj["track_id"])
        view_meshes.append(extra)
        frames_det.append(
            FrameDetections(
                fi,
                np.array(boxes).reshape(-1, 4),
                classes,
                None,
                np.array(tracks),
                float(times[fi]),
                names[fi],
            )
        )
    return _Frames(times, names, rows, view_meshes, frames_det)


def _render_frames(out: Path, static: list[dict], intr: Intrinsics, T: np.ndarray, frames: _Frames,
                   seed: int, engine: str, samples: int, cancelled, render_views, progress) -> dict:
    """The frames, rendered by Blender (``render_views``): the hall, plus each frame's people."""
    tmp = Path(tempfile.mkdtemp(prefix="bimloc-synth-"))
    try:
        return images.render_camera_frames(
            static,
            intr,
            [T] * len(frames.names),
            [out / n for n in frames.names],
            tmp,
            seed,
            engine=engine,
            samples=samples,
            lights=[
                {"position": [x, y, 4.2], "power_w": 400.0} for x in (2.0, 7.0, 12.0) for y in (-3.0, 3.0)
            ],
            ambient=0.15,
            view_meshes=frames.view_meshes,
            cancelled=cancelled,
            progress=progress,
            render_views=render_views,
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write_ground_truth(out: Path, intr: Intrinsics, T: np.ndarray, frames: _Frames) -> dict:
    """rgb.txt, the COCO detections, objects_gt.csv, floor_points.csv and camera.json; returns the lens's
    FOV consistency."""
    points = floor_points()
    write_text(
        out / "rgb.txt",
        "# frames of the fixed camera\n# timestamp filename\n"
        + "".join(f"{t:.6f} {n}\n" for t, n in zip(frames.times, frames.names, strict=True)),
    )
    write_coco(out / "detections_coco.json", DetectionSet(frames.detections, intr.width, intr.height))
    write_text(out / "objects_gt.csv",
               "frame,timestamp,object_id,class,x,y,z\n" + "\n".join(frames.rows) + "\n")
    uv, _ = intr.project_world(T, np.array([p[1:] for p in points]))
    write_text(
        out / "floor_points.csv",
        "id,x,y,z,u,v\n"
        + "".join(
            f"{p[0]},{p[1]:.6f},{p[2]:.6f},{p[3]:.6f},{u:.4f},{v:.4f}\n"
            for p, (u, v) in zip(points, uv, strict=True)
        ),
    )
    fov = fov_consistency(WIDTH, HEIGHT, HFOV_DEG, VFOV_DEG, DFOV_DEG)
    camera = {**camera_to_dict(FixedCamera(intr, T, "cctv")), "fov_consistency": fov}
    write_json(out / "camera.json", camera)
    return fov


def _camera_entry(intr: Intrinsics, T: np.ndarray, small: bool, fov: dict, render_info: dict) -> dict:
    """The manifest's ``camera``: the file, pose, the paper's lens and how it was rendered."""
    return {
        "file": "camera.json",
        "intrinsics": intrinsics_to_dict(intr),
        "T_wc": T.tolist(),
        "position_m": T[:3, 3].tolist(),
        "height_m": HEIGHT_M,
        "yaw_deg": YAW_DEG,
        "pitch_deg": PITCH_DEG,
        "roll_deg": ROLL_DEG,
        "paper_lens": {
            "hfov_deg": HFOV_DEG,
            "vfov_deg": VFOV_DEG,
            "dfov_deg": DFOV_DEG,
            "resolution": [WIDTH, HEIGHT],
            "focal_mm": 6.0,
        },
        "fov_consistency": fov,
        "note": (
            "focal length from the HFOV (47 deg) with square pixels; the stated VFOV and DFOV imply "
            "other focal lengths (see fov_consistency)"
        )
        + ("; --small halves the resolution" if small else ""),
        "rendering": {
            **render_info,
            "renderer": "Blender (bpy)",
            "distortion": images.DISTORTION_NOTE,
            "sensor_noise": images.NOISE_NOTE,
        },
    }


def _manifest_fields(model: BimModel, world: World, intr: Intrinsics, T: np.ndarray, small: bool, fov: dict,
                     render_info: dict, frames: _Frames, objects: list[dict]) -> dict:
    """The cctv scene's own manifest entries (after ``base_manifest``)."""
    return {
        "model": model_summary(model, world),
        "georeference": {
            "ifc_class": "IfcMapConversion",
            "projected_crs": PROJECTED_CRS,
            "map_conversion": MAP_CONVERSION,
        },
        "deviations": [],
        "camera": _camera_entry(intr, T, small, fov, render_info),
        "frames": {
            "file": "rgb.txt", "dir": "frames", "rate_hz": FRAME_RATE_HZ, "n_frames": len(frames.names)
        },
        "floor_points": {
            "file": "floor_points.csv",
            "columns": "id,x,y,z,u,v",
            "grid": f"{GRID_N_ALONG} along the view (x) x {GRID_N_ACROSS} across (y)",
            "spacing_m": GRID_STEP,
            "x_range_m": [GRID_X0, GRID_X0 + GRID_STEP * (GRID_N_ALONG - 1)],
            "y_range_m": [GRID_Y0, GRID_Y0 + GRID_STEP * (GRID_N_ACROSS - 1)],
            "uv": "projection through the distorted camera, OpenCV pixel centres",
            "marks": "8 cm dark squares painted on the floor (not in the IFC)",
        },
        "objects": objects,
        "objects_gt": {
            "file": "objects_gt.csv",
            "columns": "frame,timestamp,object_id,class,x,y,z",
            "point": "centre of the object's footprint on the floor (z = 0)",
        },
        "detections": {
            "file": "detections_coco.json",
            "format": "COCO dataset (images, annotations with track_id, categories)",
            "bbox": "[x, y, w, h], pixel-edge coordinates",
            "source": "min/max of the object's mesh vertices projected through the distorted camera, "
            "clipped to the image; occlusion ignored; score 1",
            "truncation": "the top image ray descends 8.3 deg (pitch -22 deg, half VFOV 13.7 deg): "
            "people are cut at the image top and their boxes clipped there",
        },
    }


def _box(intr: Intrinsics, T: np.ndarray, vertices: np.ndarray):
    """Pixel-edge [x0, y0, x1, y1] of projected vertices, clipped to the image; None when not visible."""
    uv, front = intr.project_world(T, vertices)
    if not front.all():
        return None
    x0, y0 = uv.min(axis=0) + 0.5
    x1, y1 = uv.max(axis=0) + 0.5
    x0, x1 = np.clip([x0, x1], 0.0, intr.width)
    y0, y1 = np.clip([y0, y1], 0.0, intr.height)
    if x1 - x0 < 1.0 or y1 - y0 < 1.0:
        return None
    return [float(x0), float(y0), float(x1), float(y1)]
