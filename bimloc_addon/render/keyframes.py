"""BIM keyframes at camera poses: the fast engine view (raycast: shaded PNG, 16-bit depth in mm, normals,
element ids, edges) in this process, or Blender renders (Workbench / Cycles) batched in one process.

Files per pose in DIR, named by the pose's timestamp (``%.6f``): ``<ts>.png`` (the view), and for
``fast`` also ``<ts>_depth.png`` (uint16 z-depth, mm, 0 = no hit), ``<ts>_normal.png`` (world normal
n mapped to RGB as (n + 1) / 2 · 255, written BGR by cv2), ``<ts>_element.png`` (uint16 element index
+ 1, 0 = no hit) and ``<ts>_edges.png`` (uint8, 255 = projected feature edge or edge-image pixel).
Views are of the pinhole part of the intrinsics (distortion is not rendered here).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera import Intrinsics
from ..progress import CancelFn, ProgressFn, check_cancel, no_progress
from .edges import EdgeModel, edge_image
from .raycast import MeshScene
from .shade import shaded_image

ENGINES = ("fast", "workbench", "cycles")


def _write_png(path: Path, img: np.ndarray) -> None:
    import cv2

    from ..fileio import atomic_path

    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"{path}: cv2 could not write the image")


def write_fast_keyframe(scene: MeshScene, edges: EdgeModel, intr: Intrinsics, T_wc: np.ndarray, out: Path,
                        stem: str) -> dict:
    """Raycast one view and write its five images; returns the file names."""
    pin = intr.pinhole()
    view = scene.render(pin, T_wc, outputs=("normal",))
    files = {"image": f"{stem}.png", "depth": f"{stem}_depth.png", "normal": f"{stem}_normal.png",
             "element": f"{stem}_element.png", "edges": f"{stem}_edges.png"}
    _write_png(out / files["image"], shaded_image(view))
    _write_png(out / files["depth"], np.clip(np.round(view.depth * 1000.0), 0, 65535).astype(np.uint16))
    _write_png(out / files["normal"], np.round((view.normal[..., ::-1] + 1.0) * 127.5).astype(np.uint8))
    _write_png(out / files["element"], np.clip(view.element + 1, 0, 65535).astype(np.uint16))
    projected = edges.view_edges(pin, T_wc, view).raster((pin.height, pin.width))
    _write_png(out / files["edges"], np.maximum(projected, edge_image(view)))
    return files


def render_keyframes(model, intr: Intrinsics, timestamps, poses, out, engine: str = "fast",
                     samples: int = 4, progress: ProgressFn = no_progress,
                     cancelled: CancelFn | None = None, render_views=None) -> list[dict]:
    """Render a keyframe per pose into ``out``; ``model`` is a BimModel. Returns per-pose file records.
    ``render_views``: Blender's renderer (``BlenderTools.render_views``), needed for workbench/cycles."""
    from ..errors import InputError

    if engine not in ENGINES:
        raise InputError(f"--engine must be one of {ENGINES}, not {engine!r}")
    if engine != "fast" and render_views is None:
        raise InputError(f"--engine {engine} renders with Blender: no Blender renderer was given")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stems = [f"{t:.6f}" for t in timestamps]
    records = []
    if engine == "fast":
        v, f, e = model.combined()
        scene = MeshScene(v, f, e)
        edges = EdgeModel(scene)
        for i, (stem, T) in enumerate(zip(stems, poses, strict=True)):
            check_cancel(cancelled)
            files = write_fast_keyframe(scene, edges, intr, T, out, stem)
            records.append({"timestamp": float(timestamps[i]), **files})
            progress(i + 1, len(stems), f"keyframe {stem}")
        return records
    meshes = [{"name": m.element.guid, "vertices": m.vertices if np.allclose(m.matrix, np.eye(4))
               else m.vertices @ m.matrix[:3, :3].T + m.matrix[:3, 3], "faces": m.faces,
               "rgba": _rgba(model, m)} for m in model.meshes]
    paths = [str(out / f"{stem}.png") for stem in stems]
    render_views(meshes, intr.pinhole(), list(poses), paths, engine=engine, samples=samples,
                 progress=progress, cancelled=cancelled)
    return [{"timestamp": float(t), "image": Path(p).name} for t, p in zip(timestamps, paths, strict=True)]


def _rgba(model, mesh) -> tuple:
    ids = mesh.material_ids[mesh.material_ids >= 0]
    if len(ids) and int(ids[0]) < len(model.materials):
        return tuple(model.materials[int(ids[0])]["rgba"])
    return (0.8, 0.8, 0.8, 1.0)


