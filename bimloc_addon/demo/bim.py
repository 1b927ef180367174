"""The demo's BIM step: the corridor's model.ifc imported through the batch path into out/demo/model.blend
(with its report) and sampled into the localization map out/demo/map/MAP.ply (``ctx["bim_map"]``)."""

from __future__ import annotations

import time
from pathlib import Path

from . import scene


def step(ctx) -> dict:
    """The corridor's IFC imported into out/demo/model.blend (batch path) and sampled into its map."""
    from ..bim.model import DEFAULT_EXCLUDE
    from ..bim.sampling import make_map
    from ..fileio import write_json

    out = Path(ctx["out"])
    ifc = scene(ctx, "corridor") / "model.ifc"
    t0 = time.perf_counter()
    report = ctx["blender"].import_to_blend(ifc, out / "model.blend", DEFAULT_EXCLUDE)
    write_json(out / "model.import.json", report)
    t_import = time.perf_counter() - t0
    t0 = time.perf_counter()
    summary = make_map(ifc, out / "map" / "MAP.ply", progress=ctx.get("progress"))
    ctx["bim_map"] = out / "map" / "MAP.ply"
    t_map = time.perf_counter() - t0
    return {
        "import (out/demo/model.blend)": f"{report['objects_created']} objects of "
        f"{report['products_with_body']} body products, {report['meshes']} meshes, "
        f"{report['materials']} materials, {len(report['failures'])} failed, {t_import:.1f} s",
        "map (out/demo/map/MAP.ply)": f"{summary['points']} points on {summary['elements']} elements at "
        f"100/m², {summary['points_dropped_hidden']} hidden samples dropped, {t_map:.1f} s",
    }
