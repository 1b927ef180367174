"""The demo's first data step: write the small corridor (``out/demo/scene``) and CCTV (``out/demo/cctv``)
scenes (``demo.scene``) for the later steps."""

from __future__ import annotations


def step(ctx) -> dict:
    """The synthetic scenes later steps use: the small corridor (out/demo/scene) and the small CCTV scene."""
    from ..fileio import read_json
    from . import scene

    corridor = read_json(scene(ctx, "corridor") / "manifest.json", "scene manifest")
    cctv = read_json(scene(ctx, "cctv") / "manifest.json", "scene manifest")
    rough = corridor["rough_poses"]
    return {
        "corridor (out/demo/scene)": f"{corridor['camera']['n_keyframes']} keyframes, "
        f"{corridor['lidar']['n_scans']} VLP-16 scans, {corridor['model']['n_products']} IFC products",
        "degenerate keyframes": ", ".join(sorted({d["kind"] for d in corridor["degenerate_frames"]})),
        "rough pose errors": f"{rough['min_error_deg']:.1f}-{rough['max_error_deg']:.1f}°, "
        f"{rough['min_error_m']:.2f}-{rough['max_error_m']:.2f} m",
        "cctv (out/demo/cctv)": f"{cctv['frames']['n_frames']} frames, {len(cctv['objects'])} objects, "
        "28 floor points",
    }
