"""Demo step: the paper's CCTV lens, how consistent its stated fields of view are."""

from __future__ import annotations


def step(ctx) -> dict:
    """The paper's CCTV lens: how consistent its stated fields of view are."""
    from ..camera import fov_consistency

    rep = fov_consistency(1920, 1080, 47.0, 27.0, 61.0)
    return {"VFOV implied by HFOV 47° (stated 27°)": f"{rep['fov_deg_from_first']['vfov']:.2f}°",
            "DFOV implied by HFOV 47° (stated 61°)": f"{rep['fov_deg_from_first']['dfov']:.2f}°"}
