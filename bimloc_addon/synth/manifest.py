"""manifest.json of a synthetic scene: every file, units, frames, conventions and the ground truth.

The manifest holds no timings or paths outside the scene, so the same seed gives the same bytes.
"""

from __future__ import annotations

from pathlib import Path

from ..fileio import write_json

FORMAT_VERSION = 1


def base_manifest(preset: str, seed: int, small: bool) -> dict:
    return {
        "format": "bimloc-synth",
        "version": FORMAT_VERSION,
        "preset": preset,
        "seed": seed,
        "small": small,
        "generator": f"python -m bimloc_addon synth --preset {preset} --seed {seed}"
        + (" --small" if small else ""),
        "units": {
            "length": "m",
            "time": "s",
            "angles": "degrees where a key ends in _deg, else radians",
            "depth_png": "mm (uint16)",
            "pixels": "px",
        },
        "coordinate_frames": {
            "world": "BIM frame: IFC local engineering coordinates after unit conversion, metres, Z up",
            "camera": "OpenCV: x right, y down, z forward",
            "lidar": "Velodyne: x forward, y left, z up",
            "poses": "sensor-to-world (camera-to-world T_wc) in the world frame",
        },
        "conventions": {
            "trajectories": "TUM: timestamp tx ty tz qx qy qz qw (Hamilton quaternion), '#' comments",
            "image_lists": "TUM-style: timestamp filename (relative to this folder)",
            "pixel_centre": "pixel (0, 0)'s centre is at (0.0, 0.0) (OpenCV)",
            "boxes": "COCO [x, y, w, h] in pixel-edge coordinates: (0, 0) is the image's top-left corner",
            "intrinsics": "JSON of DESIGN.md: width, height, fx, fy, cx, cy, distortion {model, coeffs}",
            "as_planned": "model.ifc",
            "as_built": "model.ifc plus the 'deviations' below",
        },
    }


def prepare_out(out: Path) -> Path:
    """Create ``out``, or clear a previous synthetic scene there; refuse a folder holding anything else."""
    import json
    import shutil

    from ..errors import InputError

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: --out must be a folder")
    if out.is_dir() and any(out.iterdir()):
        try:
            old = json.loads((out / "manifest.json").read_text())
        except (OSError, ValueError):
            old = None
        if not isinstance(old, dict) or old.get("format") != "bimloc-synth":
            raise InputError(
                f"{out}: folder is not empty and holds no BIMLoc synthetic scene (manifest.json); "
                "choose an empty or new folder"
            )
        for name in old.get("files", []):
            p = out / name
            if p.is_file() and p.resolve().is_relative_to(out.resolve()):
                p.unlink()
        for sub in ("frames", "depth", "scans"):
            if (out / sub).is_dir() and not any((out / sub).iterdir()):
                shutil.rmtree(out / sub)
    out.mkdir(parents=True, exist_ok=True)
    return out


def file_list(out: Path, names) -> list[str]:
    """The scene's files (relative to ``out``, sorted), the manifest included; all must exist."""
    files = sorted(set(names) | {"manifest.json"})
    missing = [n for n in files if n != "manifest.json" and not (Path(out) / n).is_file()]
    if missing:
        raise RuntimeError(f"synthetic scene in {out} lacks {missing[:5]}")
    return files


def write_manifest(out: Path, manifest: dict) -> None:
    write_json(Path(out) / "manifest.json", manifest)


def model_summary(model, world) -> dict:
    """The manifest's ``model`` entry: storeys, product counts and the render kind of every GlobalId."""
    from collections import Counter

    return {
        "file": "model.ifc",
        "schema": model.schema,
        "units": "metre",
        "storeys": [{"name": n, "elevation_m": e} for n, e in model.storeys],
        "n_products": len(world.parts),
        "classes": dict(sorted(Counter(p.ifc_class for p in world.parts).items())),
        "triangulated_elements": len(model.meshes),
        "triangulation_failures": len(model.failures),
        "as_planned": "model.ifc triangulated with bimloc_addon.bim.model.load_model",
        "element_kinds": {p.guid: p.kind for p in world.parts},
    }


# The depth images of the keyframe presets (corridor, walk).
DEPTH_ENTRY = {
    "file": "depth.txt",
    "dir": "depth",
    "encoding": "16-bit PNG, millimetres, 0 = no measurement",
    "scale": 1000.0,
    "kind": "z-depth along the optical axis",
    "aligned_to": "rgb (same intrinsics and distortion, pixel for pixel)",
    "source": "open3d raycast of the as-built mesh",
    "noise": "Gaussian, sigma = 0.0025 * z^2 m",
    "range_m": [0.2, 8.0],
}


def rough_poses_entry(errors) -> dict:
    """The manifest's rough-pose entry; ``errors``: per keyframe (angle deg, offset m) of rough vs GT."""
    return {
        "file": "poses_rough.txt",
        "angle_deg_range": [2.0, 5.0],
        "offset_m_range": [0.1, 0.3],
        "model": "T_rough = [R_err R_gt | t_gt + d]: error angle and offset drift smoothly (periods "
        "20-60 s) with per-frame jitter, clamped to the ranges; mostly about the vertical",
        "max_error_deg": float(errors[:, 0].max()),
        "min_error_deg": float(errors[:, 0].min()),
        "max_error_m": float(errors[:, 1].max()),
        "min_error_m": float(errors[:, 1].min()),
    }


def write_keyframe_manifest(out: Path, manifest: dict, names, extra_files) -> None:
    """List the keyframe presets' files (model, intrinsics, poses, frames, depth, ``extra_files``) in
    ``manifest["files"]`` and write it."""
    written = ["model.ifc", "intrinsics.json", "poses_gt.txt", "poses_rough.txt", "rgb.txt", "depth.txt",
               *extra_files]
    written += [f"frames/{n}.png" for n in names] + [f"depth/{n}.png" for n in names]
    manifest["files"] = file_list(out, written)
    write_manifest(out, manifest)


def write_keyframe_poses(out: Path, rel, times, gt, intr, names, seed: int):
    """poses_gt.txt, poses_rough.txt (TUM, camera-to-world, BIM frame), intrinsics.json, rgb.txt and
    depth.txt of a synthetic keyframe sequence (``rel``: seconds from its start, ``times``: timestamps,
    ``names``: the image file stems); returns (the rough poses, their errors) from ``walk.rough_poses``."""
    from ..formats.intrinsics import write_intrinsics
    from ..formats.trajectory import Trajectory, write_tum
    from .walk import rough_poses

    rough, errors = rough_poses(gt, rel, seed)
    write_tum(out / "poses_gt.txt", Trajectory(times, gt),
              "ground-truth camera-to-world poses (OpenCV axes), BIM frame")
    write_tum(out / "poses_rough.txt", Trajectory(times, rough),
              "rough camera-to-world poses: ground truth with SLAM-like drift and noise (2-5 deg, 0.1-0.3 m)")
    write_intrinsics(out / "intrinsics.json", intr)
    _write_list(out / "rgb.txt", "rgb", times, [f"frames/{n}.png" for n in names])
    _write_list(out / "depth.txt", "depth", times, [f"depth/{n}.png" for n in names])
    return rough, errors


def _write_list(path: Path, kind: str, times, files) -> None:
    from ..fileio import write_text

    lines = [f"# {kind} keyframes of a BIMLoc synthetic scene", "# timestamp filename"]
    lines += [f"{t:.6f} {f}" for t, f in zip(times, files, strict=True)]
    write_text(path, "\n".join(lines) + "\n")
