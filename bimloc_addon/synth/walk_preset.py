"""Preset ``walk``: a person with a hand-held RGB-D camera and a VLP-16 walking through ANY IFC model.

``write_walk(model_path, out_dir, ...)`` picks a storey (``storey`` or the one with the most walkable
area under a slab), builds its floor plan (``floorplan``), plans a route through its rooms and doorways
(``route``), walks it at a person's pace with turns (``walk.Walk``, camera 1.5 m above the floor), and
writes the same layout as the corridor preset: model.ifc (a copy of the input, never changed),
keyframes rendered by Blender, aligned depth, GT and rough poses, VLP-16 scans along the same route and a
manifest. As-built switches (``walk_world``) change only the rendered and scanned world.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..bim.model import load_model
from ..camera import Intrinsics
from ..errors import GeometryError, InputError
from ..formats.intrinsics import intrinsics_to_dict
from ..formats.trajectory import Trajectory, write_tum
from ..progress import no_progress
from ..render.raycast import MeshScene
from ..transforms import axis_rotation, make_pose, rotation_error_rad
from . import images, lidar
from .floorplan import floor_plan, resolve_storey
from .manifest import (
    DEPTH_ENTRY,
    base_manifest,
    prepare_out,
    rough_poses_entry,
    write_keyframe_manifest,
    write_keyframe_poses,
)
from .route import route
from .scene import as_built, combined, planned_meshes
from .walk import Walk, Waypoint
from .walk_look import LOOKS, restyle
from .walk_views import ViewChecker, clutter_pile, find_degenerate
from .walk_world import SWITCHES, as_built_deviations, kind_of

T0 = 1765700000.0
INTRINSICS = Intrinsics(
    640, 480, 605.0, 605.0, 322.3, 237.8, "opencv", (-0.092, 0.061, 0.0004, -0.0003, -0.012)
)
FISHEYE = Intrinsics(640, 480, 380.0, 380.0, 321.1, 238.4, "fisheye", (-0.012, 0.018, -0.009, 0.002))
LENSES = {"opencv": INTRINSICS, "fisheye": FISHEYE, "none": INTRINSICS.pinhole()}
CAMERA_HEIGHT_M = 1.5
AMBIENT = 0.25
EXPOSURE_S = 1.0 / 150.0
JPEG_QUALITY = 88
DEGENERATE_REASONS = {
    "blank_wall": "one wall plane fills the view under 1.2 m away: no vanishing direction",
    "corner": "two walls meeting close up fill the view: one vanishing direction (vertical)",
    "clutter": "boxes that are not in the BIM fill much of the view",
}
SCAN_HEIGHT_M = 1.2
PITCH_DEG = -4.0
SCAN_INIT_OFFSET = {"translation_m": [0.15, -0.10, 0.02], "yaw_deg": 2.0}
TURN_MIN_DEG = 8.0
CLOUD_FILE = "cloud_gt.ply"
CLOUD_VOXEL_M = 0.05
STEPS = 7  # progress steps of a walk


def pick_storey(model, space_model, storey: str | None):
    """(FloorPlan, [(storey, free m2, reason)]) : the named storey, else the one with the most free
    area among those with a slab above (falling back to all)."""
    tried, plans = [], []
    for name, elev in resolve_storey(model, storey):
        try:
            p = floor_plan(model, name, elev, space_model=space_model)
        except GeometryError as exc:
            if storey is not None:
                raise
            tried.append({"storey": name, "free_m2": 0.0, "note": str(exc).split(": ", 1)[-1]})
            continue
        plans.append(p)
        tried.append(
            {"storey": name, "free_m2": round(p.free_area_m2, 2), "ceiling": p.ceiling_z is not None}
        )
    if not plans:
        raise GeometryError(f"{model.path}: no storey has walkable space: {tried}")
    covered = [p for p in plans if p.ceiling_z is not None] or plans
    return max(covered, key=lambda p: p.free_area_m2), tried


def waypoints(poly: np.ndarray, stop_idx, look_deg: float = 60.0, detours=None) -> list[Waypoint]:
    """Walk the legs of ``poly``; turn in place at corners, look around (+look, then on) at stops;
    ``detours`` {vertex: [Waypoint, ...]} are walked on arriving at that vertex."""
    detours = detours or {}
    heads = [float(np.degrees(np.arctan2(*(b - a)[::-1]))) for a, b in zip(poly[:-1], poly[1:], strict=True)]
    wp = [Waypoint(*poly[0], heads[0]), *detours.get(0, [])]
    stops = set(stop_idx[1:-1])
    for k in range(1, len(poly) - 1):
        x, y = poly[k]
        wp.append(Waypoint(x, y, heads[k - 1]))
        wp += detours.get(k, [])
        if k in stops:
            wp.append(Waypoint(x, y, heads[k - 1] + look_deg, "", 0.5))
            wp.append(Waypoint(x, y, heads[k - 1] - look_deg * 0.5, "", 0.3))
        if abs(_wrap(heads[k] - heads[k - 1])) > TURN_MIN_DEG or k in stops or k in detours:
            wp.append(Waypoint(x, y, heads[k]))
    wp.append(Waypoint(*poly[-1], heads[-1]))
    wp += detours.get(len(poly) - 1, [])
    return wp


def detour(p, spot, view_yaw: float, label: str, dwell_s: float = 1.5) -> list[Waypoint]:
    """From route point ``p`` to ``spot``, hold ``view_yaw`` for ``dwell_s`` (labelled), and back."""
    if np.linalg.norm(np.subtract(spot, p)) < 0.05:
        return [Waypoint(*p, view_yaw, label, dwell_s)]
    hd = float(np.degrees(np.arctan2(spot[1] - p[1], spot[0] - p[0])))
    return [
        Waypoint(*p, hd),
        Waypoint(*spot, hd),
        Waypoint(*spot, view_yaw, label, dwell_s),
        Waypoint(*spot, hd + 180.0),
        Waypoint(*p, hd + 180.0),
    ]


def _wrap(a):
    return (a + 180.0) % 360.0 - 180.0


def write_walk(
    model_path,
    out_dir,
    seed: int = 0,
    small: bool = False,
    engine: str = "workbench",
    samples: int | None = None,
    look: str = "as-is",
    as_built: list[str] | tuple = (),
    keyframes: int | None = None,
    scans: int | None = None,
    storey: str | None = None,
    gap_s: float | None = 2.0,
    degenerate: bool = True,
    lens: str = "opencv",
    progress=no_progress,
    cancelled=None,
    render_views=None,
) -> dict:
    """Write a walk through ``model_path`` into ``out_dir``; returns the manifest (see walk_api.md).

    ``degenerate``: add the deliberately degenerate keyframes (blank wall, corner, clutter pile);
    ``lens``: "opencv" (radial-tangential), "fisheye" (OpenCV equidistant) or "none"; ``render_views``:
    Blender's renderer (``BlenderTools.render_views``) for the camera frames."""
    return _write(
        model_path, out_dir, seed=seed, small=small, engine=engine, samples=samples, look=look,
        switches=list(as_built), n_key=keyframes, n_scans=scans, storey=storey, gap_s=gap_s,
        degenerate=degenerate, lens=lens, progress=progress, cancelled=cancelled, render_views=render_views,
    )  # fmt: skip


def _write(model_path, out, *, seed, small, engine, samples, look, switches, n_key, n_scans, storey, gap_s,
           degenerate, lens, progress, cancelled, render_views):  # fmt: skip
    model_path = Path(model_path)
    _check_inputs(model_path, lens, look, switches)
    rng = np.random.default_rng(seed)
    progress(0, STEPS, f"loading {model_path.name}")
    full, model = _load(model_path, cancelled)
    progress(1, STEPS, "floor plan and route")
    plan, tried = pick_storey(model, full, storey)
    poly, stop_idx = _walk_route(plan, small, rng)
    intr = LENSES[lens].scaled(0.5) if small else LENSES[lens]
    z_cam = plan.floor_z + CAMERA_HEIGHT_M
    deviations, skipped = as_built_deviations(model, plan, poly, switches, rng)
    kinds = {m.element.guid: kind_of(m.element.ifc_class) for m in model.meshes}
    planned = planned_meshes(model, kinds)
    planned_scene = MeshScene(*combined(planned))
    detours, degenerate_plan = {}, {}
    if degenerate:
        progress(1, STEPS, "degenerate views")
        detours, degenerate_plan, world = _degenerate_detours(
            planned, planned_scene, deviations, plan, poly, intr, z_cam, rng
        )
    else:
        world = _built(planned, deviations)
    walk = Walk(waypoints(poly, stop_idx, detours=detours), height_m=z_cam, pitch_deg=PITCH_DEG,
                speed_m_s=1.0, turn_deg_s=60.0, seed=seed)  # fmt: skip

    out = prepare_out(out)
    shutil.copyfile(model_path, out / "model.ifc")
    checker = ViewChecker(planned_scene, world.raycaster, world.materials, intr)
    rel, gt, labels, views, dropped = _aim_keyframes(checker, walk, _keyframe_times(walk, n_key, small))
    times = T0 + rel
    names = [f"{t:.6f}" for t in times]
    rough, errors = write_keyframe_poses(out, rel, times, gt, intr, names, seed)

    progress(2, STEPS, "depth images")
    key_entries, degenerate_frames, med = _write_depth(
        out, world.raycaster, intr, gt, rough, times, names, labels, views, seed
    )

    progress(3, STEPS, "rendering keyframes with Blender")
    lights = _lights(plan, poly)
    render_info = _render_keyframes(
        out, world.meshes, model, walk, intr, rel, gt, med, names, key_entries, lights, seed,
        engine=engine, samples=samples, look=look, cancelled=cancelled, render_views=render_views,
        progress=lambda d, t, m: progress(3, STEPS, f"rendering keyframe {d}/{t}"),
    )  # fmt: skip

    progress(4, STEPS, "LiDAR scans")
    n_scans = (30 if small else 120) if n_scans is None else int(n_scans)
    scan_info, scan_files, scan_text = _write_scans(
        out, walk, plan, world.raycaster, seed, n_scans, gap_s, deviations
    )

    progress(5, STEPS, "manifest")
    manifest = base_manifest("walk", seed, small)
    manifest["generator"] = _generator(model_path, seed, small, plan, storey, switches, engine, look)
    manifest["conventions"]["as_built"] = (
        "model.ifc plus the 'deviations' below (scene.as_built applies them)"
    )
    manifest.update(
        {
            "model": _model_entry(model_path, model, kinds),
            "storey": _storey_entry(plan, tried),
            "route": _route_entry(plan, poly, stop_idx, walk),
            "as_built": {"switches": switches, "skipped": skipped},
            "deviations": deviations,
            "camera": _camera_entry(
                intr, lens, len(times), dropped, degenerate_plan, render_info, look, lights
            ),
            "rough_poses": rough_poses_entry(errors),
            "depth": DEPTH_ENTRY,
            "lidar": scan_info,
            "keyframes": key_entries,
            "degenerate_frames": degenerate_frames,
        }
    )
    write_keyframe_manifest(out, manifest, names, [*scan_text, *scan_files])
    progress(STEPS, STEPS, "done")
    return manifest


def _check_inputs(model_path: Path, lens: str, look: str, switches: list[str]) -> None:
    """InputError for a missing model or an unknown lens, look or as-built switch."""
    if not model_path.is_file():
        raise InputError(f"{model_path}: IFC model not found (synth --preset walk --model FILE.ifc)")
    if lens not in LENSES:
        raise InputError(f"lens must be one of {', '.join(LENSES)}, not {lens!r}")
    if look not in LOOKS:
        raise InputError(f"--look must be as-is, pale or textured, not {look!r}")
    bad = sorted(set(switches) - set(SWITCHES))
    if bad:
        raise InputError(f"unknown --as-built switch(es) {bad}; choose from {', '.join(SWITCHES)}")


def _load(model_path: Path, cancelled):
    """(the full model, the model without IfcSpace meshes); GeometryError when nothing has geometry."""
    full = load_model(model_path, exclude_classes=("IfcOpeningElement",), cancelled=cancelled)
    model = dataclasses.replace(full, meshes=[m for m in full.meshes if m.element.ifc_class != "IfcSpace"])
    if not model.meshes:
        raise GeometryError(f"{model_path}: no element with geometry to walk through")
    return full, model


class _World(NamedTuple):
    """The as-built world: its meshes, their ray-casting scene and one material per triangle."""

    meshes: list
    raycaster: MeshScene
    materials: np.ndarray


def _built(planned, deviations) -> _World:
    """The planned meshes with ``deviations`` applied (scene.as_built)."""
    w = as_built(planned, deviations)
    return _World(w, MeshScene(*combined(w)), np.array([m["material"] for m in w]))


def _degenerate_detours(planned, planned_scene, deviations, plan, poly, intr, z_cam, rng):
    """Detours to a clutter pile (its boxes appended to ``deviations``), a blank wall and a corner.

    Returns (detour waypoints by route vertex, the manifest's degenerate_views, the as-built world)."""
    world = _built(planned, deviations)
    detours, report = {}, {}
    checker = ViewChecker(planned_scene, world.raycaster, world.materials, intr)
    pile = clutter_pile(checker, plan, poly, _samples(poly), z_cam, rng)
    if pile is not None:
        k, yaw, boxes = pile
        deviations += boxes
        world = _built(planned, deviations)
        detours.setdefault(k, []).extend(detour(poly[k], poly[k], yaw, "clutter"))
        report["clutter"] = {"vertex": k, "yaw_deg": round(yaw, 2)}
    else:
        report["clutter"] = "skipped: no route vertex has 1.5 m of free floor before a wall"
    checker = ViewChecker(planned_scene, world.raycaster, world.materials, intr)
    for kind in ("blank_wall", "corner"):
        found = find_degenerate(checker, plan, poly, kind, z_cam, PITCH_DEG, rng)
        if found is None:
            report[kind] = "skipped: no such view reachable from the route"
            continue
        k, spot, yaw = found
        detours.setdefault(k, []).extend(detour(poly[k], spot, yaw, kind))
        report[kind] = {
            "vertex": k,
            "spot_xy_m": [round(float(x), 4) for x in spot],
            "yaw_deg": round(yaw, 2),
        }
    return detours, report, world


def _keyframe_times(walk: Walk, n_key: int | None, small: bool) -> np.ndarray:
    """Keyframe times (s into the walk): every labelled (degenerate) dwell's middle, the rest evenly over
    the walk, 0.4 s clear of those dwells."""
    if n_key is None:
        n_key = 6 if small else max(2, int(walk.duration))
    dwells = [(t0, t1) for t0, t1, a, b in walk.segments if a is b and a.label]
    held = sorted((t0 + t1) / 2 for t0, t1 in dwells)
    n_even = max(int(n_key) - len(held), 1)
    grid = np.linspace(0.25, walk.duration - 0.25, 400)
    grid = grid[[all(not (t0 - 0.4 <= t <= t1 + 0.4) for t0, t1 in dwells) for t in grid]]
    even = list(grid[np.round(np.linspace(0, len(grid) - 1, n_even)).astype(int)]) if len(grid) else []
    return np.array(sorted([*held, *even]))


def _aim_keyframes(checker: ViewChecker, walk: Walk, rel: np.ndarray):
    """Camera-to-world poses at ``rel``; an unlabelled keyframe that shows fewer than two vanishing
    directions is turned (yaw) until it does, or dropped.

    Returns (kept times, their poses, labels, vanishing directions, number dropped)."""
    keep, gt, labels, views, dropped = [], [], [], [], 0
    for t in rel:
        T = walk.pose(t)
        label = walk.state(t)[3]
        vps = checker.vanishing_directions(T)
        if not label and len(vps) < 2:
            turned = _glance_aside(checker, T)
            if turned is None:
                dropped += 1
                continue
            T, vps = turned
        keep.append(t)
        gt.append(T)
        labels.append(label)
        views.append(vps)
    return np.array(keep), np.array(gt), labels, views, dropped


def _glance_aside(checker: ViewChecker, T: np.ndarray):
    """(the pose ``T`` turned about world z by the first yaw that shows >= 2 vanishing directions, those
    directions), or None."""
    for dyaw in (15, -15, 30, -30, 45, -45, 60, -60, 90, -90, 135, -135, 180):
        T2 = T.copy()
        T2[:3, :3] = axis_rotation("z", np.radians(dyaw)) @ T[:3, :3]
        vps = checker.vanishing_directions(T2)
        if len(vps) >= 2:
            return T2, vps
    return None


def _write_depth(out: Path, raycaster: MeshScene, intr, gt, rough, times, names, labels, views, seed):
    """depth/<name>.png (mm, sensor noise) for each keyframe.

    Returns (the manifest's keyframes, its degenerate_frames, the median depth per keyframe in m, 3.0
    where nothing was hit)."""
    rays = images.camera_rays(intr)
    key_entries, degenerate, med = [], [], []
    for i, (n, T) in enumerate(zip(names, gt, strict=True)):
        z = images.depth_image(raycaster, intr, T, rays)
        images.write_png(
            out / "depth" / f"{n}.png", images.depth_png_mm(z, np.random.default_rng([seed, i, 23]))
        )
        hit = z > 0
        med.append(float(np.median(z[hit])) if hit.any() else 3.0)
        entry = {
            "timestamp": float(times[i]),
            "rgb": f"frames/{n}.png",
            "depth": f"depth/{n}.png",
            "degenerate": labels[i] or None,
            "vanishing_directions": views[i],
            "median_depth_m": round(med[-1], 4) if hit.any() else None,
            "rough_error_deg": round(
                float(np.degrees(rotation_error_rad(gt[i][:3, :3], rough[i][:3, :3]))), 4
            ),
            "rough_error_m": round(float(np.linalg.norm(gt[i][:3, 3] - rough[i][:3, 3])), 4),
        }
        key_entries.append(entry)
        if labels[i]:
            degenerate.append(
                {k: entry[k] for k in ("timestamp", "rgb", "median_depth_m")}
                | {"kind": labels[i], "reason": DEGENERATE_REASONS[labels[i]]}
            )
    return key_entries, degenerate, med


def _render_keyframes(out, world_meshes, model, walk, intr, rel, gt, med, names, key_entries, lights, seed,
                      *, engine, samples, look, cancelled, render_views, progress) -> dict:  # fmt: skip
    """frames/<name>.png rendered by Blender with motion blur and exposure drift (recorded in
    ``key_entries``); returns the manifest's camera.rendering entries from the renderer and this preset."""
    samples = samples if samples is not None else (5 if engine == "workbench" else 24)
    render_world, materials = restyle(world_meshes, model, look, np.random.default_rng([seed, 41]))
    pin = intr.covering_pinhole()
    ev = _exposures(rel, seed)
    blur = [_blur_vector(walk, t, T, pin, d) for t, T, d in zip(rel, gt, med, strict=True)]
    for e, b_px, ev_i in zip(key_entries, blur, ev, strict=True):
        e["exposure_ev"] = round(float(ev_i), 3)
        e["motion_blur_px"] = round(float(np.hypot(*b_px)), 2)

    def post(i, img):
        return _motion_blur(img, blur[i]) * 2.0 ** ev[i]

    tmp = Path(tempfile.mkdtemp(prefix="bimloc-walk-"))
    try:
        render_info = images.render_camera_frames(
            render_world,
            intr,
            gt,
            [out / "frames" / f"{n}.png" for n in names],
            tmp,
            seed,
            engine=engine,
            samples=samples,
            lights=lights,
            ambient=AMBIENT,
            cancelled=cancelled,
            progress=progress,
            post=post,
            jpeg_quality=JPEG_QUALITY,
            materials=materials,
            render_views=render_views,
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    render_info.update(
        {
            "look": look,
            "lights": f"{len(lights)} ceiling area lights (soft), ambient sky {AMBIENT}",
            "motion_blur": f"linear, the image motion of the median-depth point over {EXPOSURE_S} s "
            "(keyframes[].motion_blur_px)",
            "exposure": "auto-exposure drift: gain 2^ev per frame (keyframes[].exposure_ev)",
            "jpeg_quality": JPEG_QUALITY,
        }
    )
    return render_info


def _generator(model_path: Path, seed, small, plan, storey, switches, engine, look) -> str:
    """The command line that writes this walk again."""
    return (
        f"python -m bimloc_addon synth --preset walk --model {model_path.name} --seed {seed}"
        + (" --small" if small else "")
        + (f" --storey {plan.storey}" if storey else "")
        + (f" --as-built {','.join(switches)}" if switches else "")
        + f" --engine {engine} --look {look}"
    )


def _model_entry(model_path: Path, model, kinds: dict) -> dict:
    """The manifest's model: the IFC file and what its triangulation gave."""
    return {
        "file": "model.ifc",
        "source_name": model_path.name,
        "schema": model.schema,
        "units": "metre",
        "storeys": [{"name": n, "elevation_m": e} for n, e in model.storeys],
        "triangulated_elements": len(model.meshes),
        "triangles": int(sum(len(m.faces) for m in model.meshes)),
        "triangulation_failures": len(model.failures),
        "repaired_attributes": model.repaired_attributes,
        "as_planned": "model.ifc triangulated with bimloc_addon.bim.model.load_model",
        "element_kinds": kinds,
    }


def _storey_entry(plan, tried) -> dict:
    """The manifest's storey: the walked floor plan (heights in m, BIM frame) and the candidates."""
    return {
        "name": plan.storey,
        "elevation_m": plan.elevation_m,
        "floor_z_m": round(plan.floor_z, 4),
        "ceiling_z_m": None if plan.ceiling_z is None else round(plan.ceiling_z, 4),
        "footprint_source": plan.footprint_source,
        "free_area_m2": round(plan.free_area_m2, 2),
        "spaces": [s["name"] for s in plan.spaces],
        "candidates": tried,
    }


def _route_entry(plan, poly: np.ndarray, stop_idx, walk: Walk) -> dict:
    """The manifest's route: the polyline (m, BIM frame xy), its stops, length, duration and clearance."""
    return {
        "polyline_xy_m": [[round(float(x), 4), round(float(y), 4)] for x, y in poly],
        "stops": [int(s) for s in stop_idx],
        "length_m": round(float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum()), 3),
        "duration_s": round(float(walk.duration), 3),
        "min_clearance_m": round(float(plan.clearance_at(_samples(poly)).min()), 3),
        "planner": "shortest clear grid path (bimloc_addon.synth.route), 0.3 m from obstacles",
    }


def _camera_entry(intr, lens, n_keyframes, dropped, degenerate_plan, render_info, look, lights) -> dict:
    """The manifest's camera: intrinsics, keyframe checks, degenerate views and rendering."""
    return {
        "intrinsics": intrinsics_to_dict(intr),
        "model": "hand-held RGB-D camera (D435i-like) at ~1.5 m above the floor",
        "n_keyframes": n_keyframes,
        "lens": lens,
        "keyframe_check": "every keyframe not labelled degenerate shows >= 2 vanishing directions of"
        " BIM edges (synth.walk_views); others were turned (yaw) until they did, or dropped",
        "dropped_keyframes": dropped,
        "degenerate_views": degenerate_plan,
        "height_m": CAMERA_HEIGHT_M,
        "mean_pitch_deg": PITCH_DEG,
        "gait_bob": "2 cm vertical, 0.8 deg pitch/roll",
        "rendering": {
            **render_info,
            "renderer": "Blender (bpy)",
            "look": look,
            "distortion": images.DISTORTION_NOTE,
            "sensor_noise": images.NOISE_NOTE,
            "lights": len(lights),
        },
    }


def _walk_route(plan, small: bool, rng):
    """(route polyline, stop indices) through 8 rooms, or 3 cut after 8 m for a small walk."""
    poly, stop_idx = route(plan, 3 if small else 8, rng)
    if small:
        poly, stop_idx = _shorten(poly, stop_idx, 8.0)
    return poly, stop_idx


def _samples(poly):
    from .walk_world import route_samples

    return route_samples(poly)


def _shorten(poly, stop_idx, max_m):
    """The route cut after ``max_m`` metres (small walks)."""
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    if d[-1] <= max_m:
        return poly, stop_idx
    k = int(np.searchsorted(d, max_m))
    u = (max_m - d[k - 1]) / (d[k] - d[k - 1])
    end = poly[k - 1] + u * (poly[k] - poly[k - 1])
    new = np.vstack([poly[:k], end])
    return new, [s for s in stop_idx if s < k] + [k]


def _lights(plan, poly) -> list[dict]:
    """Soft ceiling panels (1.2 x 0.6 m area lights facing down) every ~3 m along the route (Cycles)."""
    z = (plan.ceiling_z - 0.35) if plan.ceiling_z is not None else plan.floor_z + 2.3
    pts = _samples(poly)[::60]
    return [
        {"type": "AREA", "position": [float(x), float(y), z], "power_w": 70.0, "size_m": (1.2, 0.6)}
        for x, y in pts
    ]


def _exposures(rel: np.ndarray, seed: int) -> np.ndarray:
    """Per-keyframe exposure change (EV): a slow auto-exposure drift (+-0.35 EV) plus jitter."""
    rng = np.random.default_rng([seed, 43])
    ev = 0.35 * np.sin(2 * np.pi * rel / rng.uniform(12.0, 20.0) + rng.uniform(0, 2 * np.pi))
    return np.clip(ev + rng.normal(0.0, 0.08, len(rel)), -0.5, 0.5)


def _blur_vector(walk: Walk, t: float, T: np.ndarray, pin: Intrinsics, depth_m: float) -> np.ndarray:
    """Pinhole image motion (px) of the point at ``depth_m`` on the optical axis over the exposure."""
    from ..transforms import invert

    p = T[:3, :3] @ np.array([0.0, 0.0, depth_m]) + T[:3, 3]
    ends = []
    for dt in (-EXPOSURE_S / 2, EXPOSURE_S / 2):
        Tt = T @ invert(walk.pose(t)) @ walk.pose(t + dt)  # the walk's motion applied to this keyframe
        px, _ = pin.project_world(Tt, p[None])
        ends.append(px[0])
    return ends[1] - ends[0]


def _motion_blur(img: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Average of the image along the motion vector ``v`` (px): a line kernel."""
    import cv2

    n = int(np.ceil(np.hypot(*v)))
    if n < 1:
        return img
    k = np.zeros((2 * n + 1, 2 * n + 1), np.float32)
    for s in np.linspace(-0.5, 0.5, 4 * n + 1):
        k[int(round(n + s * v[1])), int(round(n + s * v[0]))] += 1.0
    return cv2.filter2D(img, -1, k / k.sum(), borderType=cv2.BORDER_REPLICATE)


def _write_cloud(path: Path, pts: np.ndarray) -> None:
    """Binary little-endian PLY (float32 x y z) of ``pts`` voxel-downsampled to CLOUD_VOXEL_M."""
    from ..fileio import atomic_path

    key = np.floor(pts / CLOUD_VOXEL_M).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    p = pts[np.sort(first)].astype("<f4")
    head = f"ply\nformat binary_little_endian 1.0\nelement vertex {len(p)}\n"
    head += "property float x\nproperty float y\nproperty float z\nend_header\n"
    with atomic_path(path, suffix=".ply") as tmp:
        tmp.write_bytes(head.encode("ascii") + p.tobytes())


def _write_scans(out: Path, walk: Walk, plan, raycaster: MeshScene, seed: int, n: int, gap_s, deviations):
    """``n`` VLP-16 scans at 10 Hz (a trolley at 1.2 m following the walk, level), over the part of the
    walk that passes closest to the moved wall (else its middle); with ``gap_s`` also scans_gap.txt.

    Returns (the manifest's lidar entry, the scan files, the text files written)."""
    from ..fileio import write_text

    text = ["scans.txt", "scans_gt.txt", "scans_init.txt"]
    if n <= 0:
        return {"n_scans": 0}, [], []
    moved = next((d for d in deviations if d["kind"] == "moved"), None)
    rel = _scan_times(walk, n, moved)
    times = T0 + rel
    poses = _scan_poses(walk, plan, rel)
    names = [f"scans/{t:.6f}.pcd" for t in times]
    counts, world_pts = [], []
    for i, (T, name) in enumerate(zip(poses, names, strict=True)):
        pts, inten, rg = lidar.scan(raycaster, T, np.random.default_rng([seed, i, 31]))
        lidar.write_pcd(out / name, pts, inten, rg)
        counts.append(len(pts))
        world_pts.append(pts.astype(np.float64) @ T[:3, :3].T + T[:3, 3])
    _write_cloud(out / CLOUD_FILE, np.vstack(world_pts))
    text.append(CLOUD_FILE)
    header = "# VLP-16 scans of a BIMLoc synthetic walk (binary PCD, sensor frame)\n# timestamp filename\n"
    write_text(
        out / "scans.txt", header + "".join(f"{t:.6f} {m}\n" for t, m in zip(times, names, strict=True))
    )
    write_tum(
        out / "scans_gt.txt", Trajectory(times, poses), "ground-truth VLP-16 sensor-to-world poses, BIM frame"
    )
    write_tum(
        out / "scans_init.txt",
        Trajectory(times[:1], _scan_init_pose(poses[0])[None]),
        "initial VLP-16 pose: the first ground-truth pose perturbed (see manifest lidar.init)",
    )
    info = _lidar_entry(rel, times, counts)
    if gap_s and rel[-1] - rel[0] > gap_s + 0.2:
        info["gap_variant"] = _write_gap_variant(out, rel, times, names, gap_s, header)
        text.append("scans_gap.txt")
    return info, names, text


def _scan_times(walk: Walk, n: int, moved) -> np.ndarray:
    """``n`` scan times (s into the walk) at lidar.RATE_HZ, centred where the walk passes closest to the
    moved wall's planned centre (else its middle), kept inside the walk."""
    span = (n - 1) / lidar.RATE_HZ
    t_all = np.arange(0.0, walk.duration, 0.1)
    if moved is not None:
        c = np.asarray(moved["planned_center_m"][:2])
        centre = t_all[np.argmin([np.hypot(*(np.array(walk.state(t)[:2]) - c)) for t in t_all])]
    else:
        centre = walk.duration / 2
    start = float(np.clip(centre - span / 2, 0.0, max(0.0, walk.duration - span)))
    return start + np.arange(n) / lidar.RATE_HZ


def _scan_poses(walk: Walk, plan, rel: np.ndarray) -> np.ndarray:
    """Level sensor-to-world poses (N, 4, 4) at SCAN_HEIGHT_M above the floor, heading along the walk."""
    poses = []
    for t in rel:
        x, y, yaw, _ = walk.state(t)
        poses.append(make_pose(axis_rotation("z", yaw), (x, y, plan.floor_z + SCAN_HEIGHT_M)))
    return np.array(poses)


def _scan_init_pose(gt: np.ndarray) -> np.ndarray:
    """``gt`` perturbed by SCAN_INIT_OFFSET: R = Rz(yaw_deg) R_gt, t = t_gt + translation_m."""
    dT = make_pose(
        axis_rotation("z", np.radians(SCAN_INIT_OFFSET["yaw_deg"])), SCAN_INIT_OFFSET["translation_m"]
    )
    init = gt.copy()
    init[:3, :3] = dT[:3, :3] @ init[:3, :3]
    init[:3, 3] += dT[:3, 3]
    return init


def _lidar_entry(rel: np.ndarray, times: np.ndarray, counts: list[int]) -> dict:
    """The manifest's lidar entry: the sensor model, files, window (s into the walk) and cloud."""
    return {
        "model": "Velodyne VLP-16",
        "file": "scans.txt",
        "dir": "scans",
        "gt": "scans_gt.txt",
        "rate_hz": lidar.RATE_HZ,
        "n_scans": len(times),
        "window_s": [round(float(rel[0]), 3), round(float(rel[-1]), 3)],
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
        "world": "as-built (deviations)",
        "cloud": {
            "file": CLOUD_FILE,
            "frame": "world (BIM), m",
            "voxel_m": CLOUD_VOXEL_M,
            "what": "all scans placed by their GT poses, voxel-downsampled (binary PLY x y z)",
        },
        "points_per_scan": {"min": int(min(counts)), "max": int(max(counts))},
        "init": {
            "file": "scans_init.txt",
            "perturbation": SCAN_INIT_OFFSET,
            "applied_as": "R = Rz(yaw_deg) R_gt, t = t_gt + translation_m",
        },
    }


def _write_gap_variant(out: Path, rel, times, names, gap_s: float, header: str) -> dict:
    """scans_gap.txt: the scan list without the ``gap_s`` seconds in the window's middle; returns the
    manifest's lidar.gap_variant."""
    from ..fileio import write_text

    mid = (rel[0] + rel[-1]) / 2
    gap = (mid - gap_s / 2, mid + gap_s / 2)
    in_gap = (rel >= gap[0] - 1e-9) & (rel < gap[1] - 1e-9)
    write_text(
        out / "scans_gap.txt",
        header.replace("scans", f"scans with a {gap_s:g} s gap", 1)
        + "".join(f"{t:.6f} {m}\n" for t, m, g in zip(times, names, in_gap, strict=True) if not g),
    )
    return {
        "file": "scans_gap.txt",
        "gap_s": float(gap_s),
        "missing_first_last": [float(times[in_gap][0]), float(times[in_gap][-1])],
        "n_missing": int(in_gap.sum()),
        "note": "the same scans with those in the gap left out (as after a dropped link)",
    }
