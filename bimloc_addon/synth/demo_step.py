"""The demo's first data step: write the small corridor (``out/demo/scene``) and CCTV (``out/demo/cctv``)
scenes and hand them to later steps as ``ctx["synth_corridor_small"]`` and ``ctx["cctv"]``."""

from __future__ import annotations

from pathlib import Path


def step_synth(ctx) -> dict:
    from .cli import generate

    out = Path(ctx["out"])
    seed = ctx.get("seed", 0)
    kw = {"seed": seed, "small": True, "progress": ctx.get("progress"),
          "render_views": ctx["blender"].render_views}
    corridor = generate("corridor", out / "scene", **kw)
    cctv = generate("cctv", out / "cctv", **kw)
    ctx["synth_corridor_small"], ctx["cctv"] = out / "scene", out / "cctv"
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
