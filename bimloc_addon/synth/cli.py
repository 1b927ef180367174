"""``synth --preset corridor|cctv|large --seed N --out DIR [--small]``: write a synthetic scene."""

from __future__ import annotations

import time
from pathlib import Path

from ..errors import InputError

PRESETS = ("corridor", "cctv", "large")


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
        default="workbench",
        help="Blender render engine (workbench: fast, studio light; cycles: point lights, slower)",
    )
    p.add_argument(
        "--samples",
        type=int,
        default=5,
        help="samples per pixel (Cycles) or anti-aliasing samples (Workbench: 1 = FXAA, 5, 8, 11, 16, 32)",
    )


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
) -> dict:
    """Write the scene of ``preset`` into ``out`` and return its manifest."""
    from ..progress import no_progress

    progress = progress or no_progress
    out = Path(out)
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
    kw = {"storeys": storeys} if preset == "large" else {"engine": engine, "samples": samples,
                                                          "cancelled": cancelled}
    return write(out, seed, small=small, progress=progress, **kw)


def run(args) -> int:
    from ..progress import ProgressLine

    t0 = time.perf_counter()
    storeys = args.storeys
    if args.products is not None:
        from .large import storeys_for

        storeys = storeys_for(args.products)
    m = generate(args.preset, args.out, args.seed, args.small, args.engine, args.samples, ProgressLine(),
                 storeys=storeys)
    print(f"synth {args.preset}: {len(m['files'])} files in {args.out} ({time.perf_counter() - t0:.1f} s)")
    return 0
