"""``synth --preset corridor|cctv|large|walk --seed N --out DIR [--small]``: write a synthetic scene.

``--preset walk`` also takes ``--model FILE.ifc`` (required) and ``--storey``, ``--keyframes``,
``--scans``, ``--look``, ``--as-built``, ``--gap-s`` (see synth.walk_preset.write_walk)."""

from __future__ import annotations

import time

from ..errors import InputError
from ..synth.presets import PRESETS, generate

# reads back what it wrote: no command-wide output transaction (cli.run_command)
OUTPUT_TRANSACTION = False


def add_arguments(p):
    p.add_argument("--preset", required=True, choices=PRESETS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output folder (created; existing files are replaced)")
    p.add_argument("--small", action="store_true", help="a reduced scene that unit tests generate in seconds")
    p.add_argument(
        "--storeys",
        type=int,
        help="large preset: number of storeys, 620 products each (default 34: 21,080 products; 162: 100,440)",
    )
    p.add_argument(
        "--products",
        type=int,
        help="large preset: at least this many products (sets --storeys; e.g. 100000 -> 162 storeys)",
    )
    p.add_argument(
        "--engine",
        choices=("workbench", "cycles"),
        default=None,
        help="Blender render engine (workbench: fast, studio light; cycles: lights, slower); default "
        "workbench, cycles for --preset walk",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=None,
        help="samples per pixel (Cycles) or anti-aliasing samples (Workbench: 1 = FXAA, 5, 8, 11, 16, 32); "
        "default 5 (walk: 5 Workbench, 24 Cycles)",
    )
    w = p.add_argument_group("--preset walk")
    w.add_argument("--model", help="IFC file to walk through (walk: required)")
    w.add_argument("--storey", help="storey name (exact, case-insensitive or part of it) or 0-based index")
    w.add_argument("--keyframes", type=int, help="number of keyframes, evenly over the walk (default: 1/s)")
    w.add_argument("--scans", type=int, help="number of VLP-16 scans at 10 Hz (default 120, small 30)")
    w.add_argument("--look", choices=("as-is", "pale", "textured"), default="as-is",
                   help="surface look: the IFC's styles, low-contrast pastel paint, or textured")
    w.add_argument("--as-built", default="",
                   help="comma-separated as-built deviations: "
                   "moved-wall,furniture,people,missing-floor,ceiling")
    w.add_argument("--gap-s", type=float, default=2.0, help="seconds left out of scans_gap.txt (0: none)")


def run(args, blender) -> int:
    from ..progress import ProgressLine

    t0 = time.perf_counter()
    if args.preset == "walk":
        from ..synth.walk_preset import write_walk

        if not args.model:
            raise InputError("synth --preset walk needs --model FILE.ifc")
        m = write_walk(
            args.model, args.out, seed=args.seed, small=args.small, engine=args.engine or "cycles",
            samples=args.samples, look=args.look,
            as_built=[s.strip() for s in args.as_built.split(",") if s.strip()],
            keyframes=args.keyframes, scans=args.scans, storey=args.storey, gap_s=args.gap_s or None,
            progress=ProgressLine(), render_views=blender.render_views,
        )
        print(f"synth walk: {len(m['files'])} files in {args.out} ({time.perf_counter() - t0:.1f} s)")
        return 0
    storeys = args.storeys
    if args.products is not None:
        from ..synth.large import storeys_for

        storeys = storeys_for(args.products)
    m = generate(args.preset, args.out, args.seed, args.small, args.engine, args.samples, ProgressLine(),
                 storeys=storeys, render_views=blender.render_views)
    print(f"synth {args.preset}: {len(m['files'])} files in {args.out} ({time.perf_counter() - t0:.1f} s)")
    return 0
