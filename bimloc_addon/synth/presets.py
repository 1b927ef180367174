"""The synthetic scenes by preset name (``synth --preset``, the demo, the tests' fixtures): corridor, cctv,
large (``corridor.write``, ``cctv.write``, ``large.write``) and walk (``walk_preset.write_walk``)."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError

PRESETS = ("corridor", "cctv", "large", "walk")


def generate(
    preset: str,
    out,
    seed: int = 0,
    small: bool = False,
    engine: str = "workbench",
    samples: int = 5,
    progress=None,
    cancelled=None,
    storeys: int | None = None,
    render_views=None,
    **walk,
) -> dict:
    """Write the scene of ``preset`` into ``out`` and return its manifest. ``walk``: the keyword
    arguments of ``walk_preset.write_walk`` (``model`` the IFC path, required for preset walk);
    ``render_views``: Blender's renderer (``BlenderTools.render_views``) for the camera frames."""
    from ..progress import no_progress

    progress = progress or no_progress
    out = Path(out)
    if preset == "walk":
        from .walk_preset import write_walk

        if not walk.get("model"):
            raise InputError("preset walk needs model=FILE.ifc")
        walk.setdefault("samples", None if samples == 5 else samples)
        return write_walk(walk.pop("model"), out, seed=seed, small=small, engine=engine,
                          progress=progress, cancelled=cancelled, render_views=render_views, **walk)
    if preset == "corridor":
        from .corridor import write
    elif preset == "cctv":
        from .cctv import write
    elif preset == "large":
        from .large import write
    else:
        raise InputError(f"unknown preset {preset!r}; expected one of {PRESETS}")
    if storeys is not None and preset != "large":
        raise InputError(f"--storeys/--products apply to the large preset only (not {preset!r})")
    engine = engine or "workbench"
    samples = 5 if samples is None else samples
    kw = {"storeys": storeys} if preset == "large" else {
        "engine": engine, "samples": samples, "cancelled": cancelled, "render_views": render_views}
    return write(out, seed, small=small, progress=progress, **kw)
