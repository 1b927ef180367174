"""``run PROJECT.toml [--force] [--only STEP ...]``: run a batch project (see bimloc_addon/project.py)."""

from __future__ import annotations

# reads back what it wrote: no command-wide output transaction (cli.run_command)
OUTPUT_TRANSACTION = False


def add_arguments(p):
    p.add_argument("project", help="project file (TOML): [project] and [[step]] tables")
    p.add_argument("--force", action="store_true", help="run every step, even those that are up to date")
    p.add_argument(
        "--only",
        action="append",
        metavar="STEP",
        help="run only this step (its command, or its label like 02-camera-info); repeatable",
    )


def run(args) -> int:
    from .project import run_project

    summary = run_project(args.project, force=args.force, only=args.only)
    print(f"\nBIMLoc project {summary['name']} — outputs under {summary['out']}")
    for s in summary["steps"]:
        print(f"  {s['label']:<24} {s['status']:<8} {s['seconds']:7.1f} s")
    for key in ("blend", "report"):
        if key in summary:
            print(f"  {key}: {summary[key]}")
    return 0
