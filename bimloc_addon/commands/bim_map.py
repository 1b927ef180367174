"""``bim-map MODEL.ifc --out MAP.ply [--storey NAME] [--density PTS_PER_M2] [--exclude IfcDoor,...]``."""

from __future__ import annotations

from ..bim.sampling import DEFAULT_DENSITY_PTS_PER_M2, make_map


def add_arguments(p):
    p.add_argument("ifc", help="the IFC model")
    p.add_argument("--out", required=True, help="MAP.ply (MAP.elements.json, MAP.mesh.ply beside it)")
    p.add_argument("--storey", help="sample only this storey (name or GlobalId); default: every storey")
    p.add_argument("--density", type=float, default=DEFAULT_DENSITY_PTS_PER_M2,
                   help=f"points per m² of surface (default {DEFAULT_DENSITY_PTS_PER_M2:g}: 10 cm spacing)")
    p.add_argument("--exclude", default="",
                   help="IFC classes to leave out, with subclasses (e.g. IfcDoor,IfcFurnishingElement)")
    p.add_argument("--keep-hidden", action="store_true",
                   help="keep samples no sensor can see (contact faces, faces inside elements)")
    p.add_argument("--seed", type=int, default=0)


def run(args) -> int:
    from ..progress import ProgressLine

    exclude = [c.strip() for c in args.exclude.split(",") if c.strip()]
    s = make_map(args.ifc, args.out, args.storey, args.density, exclude, args.keep_hidden, args.seed,
                 ProgressLine())
    print(f"bim-map: {s['points']} points on {s['elements']} elements ({s['triangles']} triangles, storeys "
          f"{', '.join(s['storeys']) or '-'}; {s['points_dropped_hidden']} hidden samples dropped, "
          f"{len(s['failures'])} products failed to triangulate) -> {', '.join(s['files'])}")
    return 0
