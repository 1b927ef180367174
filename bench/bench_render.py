"""Fast BIM views: raycast time per 640x480 view of duplex.ifc (every pixel vs the adaptive stride-2
default; which outputs), edge image and projected feature edges, against the original implementation
(rays rebuilt per call, every pixel, float64 post-processing) re-created here for the ratio."""

from __future__ import annotations

import os
import time

import numpy as np

from bench.common import ROOT, timed, write_section

MODEL = ROOT.parent / "shared" / "data" / "ifc" / "duplex.ifc"


def _original_render(scene, intr, T_wc):
    """The first raycast.py render: directions rebuilt in float64 per call, face normals gathered."""
    h, w = intr.height, intr.width
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1).reshape(
        -1, 3
    )
    norm = np.linalg.norm(d_cam, axis=1)
    d_world = (d_cam / norm[:, None]) @ T_wc[:3, :3].T
    t, face = scene.cast(np.broadcast_to(T_wc[:3, 3], d_world.shape), d_world)
    hit = face >= 0
    normal = np.zeros((len(t), 3))
    normal[hit] = scene.face_normals[face[hit]]
    flip = np.einsum("ij,ij->i", normal, d_world) > 0
    normal[flip] *= -1
    return np.where(hit, t / norm, 0.0), normal


def main():
    from bimloc_addon.bim.model import load_model
    from bimloc_addon.camera import Intrinsics
    from bimloc_addon.render.edges import EdgeModel, edge_image
    from bimloc_addon.render.raycast import MeshScene
    from bimloc_addon.transforms import look_at

    v, f, e = load_model(MODEL).combined()
    t0 = time.perf_counter()
    scene = MeshScene(v, f, e)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    edges = EdgeModel(scene)
    edges_s = time.perf_counter() - t0
    intr = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
    c = v.mean(axis=0)
    poses = [
        look_at(c + [0.0, -3.0, 0.0], c + [1.0, 0.0, 0.0]),
        look_at(c + [2.0, 1.0, -1.0], c + [3.0, 4.0, -1.2]),
        look_at(c + [-2.0, -6.0, 0.3], c + [1.0, -6.5, 0.0]),
    ]
    rows, data = (
        [],
        {
            "model": MODEL.name,
            "triangles": len(f),
            "planes": scene.n_planes,
            "feature_edges": len(edges.edges_world),
            "scene_build_s": build_s,
            "feature_edges_s": edges_s,
            "views": [],
        },
    )
    for i, T in enumerate(poses):
        ref = scene.render(intr, T, stride=1)
        t_orig, _ = timed(_original_render, scene, intr, T, repeat=7)
        t_full, _ = timed(scene.render, intr, T, outputs=("normal",), stride=1, repeat=7)
        t_depth, view = timed(scene.render, intr, T, outputs=(), repeat=7)
        t_norm, viewn = timed(scene.render, intr, T, outputs=("normal",), repeat=7)
        c0 = time.process_time()
        for _ in range(7):
            scene.render(intr, T, outputs=("normal",))
        cpu_norm = (time.process_time() - c0) / 7
        c0 = time.process_time()
        for _ in range(7):
            _original_render(scene, intr, T)
        cpu_orig = (time.process_time() - c0) / 7
        t_eimg, _ = timed(edge_image, viewn, repeat=7)
        t_proj, pe = timed(edges.view_edges, intr, T, view, repeat=7)
        both = ref.hit & view.hit
        err = float(np.abs(view.depth - ref.depth)[both].max())
        mism = float((view.plane != ref.plane).mean())
        rec = {
            "view": i,
            "ms_original": 1e3 * t_orig,
            "ms_every_pixel": 1e3 * t_full,
            "ms_depth_ids": 1e3 * t_depth,
            "ms_with_normals": 1e3 * t_norm,
            "ms_edge_image": 1e3 * t_eimg,
            "ms_projected_edges": 1e3 * t_proj,
            "rays_cast": view.n_rays,
            "max_depth_error_m": err,
            "plane_mismatch": mism,
            "visible_edge_samples": len(pe),
            "cpu_ms_with_normals": 1e3 * cpu_norm,
            "cpu_ms_original": 1e3 * cpu_orig,
        }
        data["views"].append(rec)
        rows.append(
            f"| {i} | {rec['ms_original']:.1f} | {rec['ms_every_pixel']:.1f} | {rec['ms_depth_ids']:.1f} | "
            f"{rec['ms_with_normals']:.1f} | {rec['ms_edge_image']:.1f} | {rec['ms_projected_edges']:.1f} | "
            f"{view.n_rays} | {err:.1e} | {100 * mism:.2f}% |"
        )
    med = {
        k: float(np.median([r[k] for r in data["views"]]))
        for k in (
            "ms_original",
            "ms_depth_ids",
            "ms_with_normals",
            "ms_edge_image",
            "ms_projected_edges",
            "cpu_ms_with_normals",
            "cpu_ms_original",
        )
    }
    data["median"] = med
    table = (
        "| view | original (ms) | every pixel (ms) | stride 2: depth+ids (ms) | + normals (ms) "
        "| edge image (ms) | projected edges (ms) | rays cast | max depth diff (m) | plane ids differing |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
        + "\n".join(rows)
        + f"\n\nduplex.ifc: {len(f)} triangles, {scene.n_planes} planes, "
        f"{len(edges.edges_world)} feature edges; "
        f"scene build {build_s:.2f} s, feature edges {edges_s:.2f} s. Median view (depth, ids, normals) "
        f"{med['ms_with_normals']:.1f} ms vs {med['ms_original']:.1f} ms originally "
        f"({med['ms_original'] / med['ms_with_normals']:.1f}x); CPU time (both cores summed) "
        f"{med['cpu_ms_with_normals']:.1f} ms vs {med['cpu_ms_original']:.1f} ms; load average "
        f"{os.getloadavg()[0]:.1f} on 2 cores during the run (other jobs), so wall times are inflated; "
        "goal ≤ 30 ms. Differences against "
        "every-pixel casting come from coincident faces of two elements (z-fighting) and sub-stride slivers."
    )
    write_section("render", "Fast BIM views (raycast, 640x480)", table, data)
    print(table)
