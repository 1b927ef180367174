"""``demo``: the whole pipeline on the built-in synthetic scene, ending with a table of what it measured
(the steps: ``demo/``)."""

from __future__ import annotations

from pathlib import Path

# reads back what it wrote: no command-wide output transaction (cli.run_command)
OUTPUT_TRANSACTION = False


def add_arguments(p):
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--seed", type=int, default=0)


def run(args, blender) -> int:
    from ..demo import run_steps
    from ..progress import ProgressLine

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = run_steps({"out": out, "seed": args.seed, "progress": ProgressLine(), "blender": blender})
    width = max(len(r[0]) for r in rows)
    print("\nBIMLoc demo — results under", out)
    for name, dt, fig in rows:
        print(f"  {name.ljust(width)}  {dt:>7}  {fig}")
    return 0
