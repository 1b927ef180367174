"""``run PROJECT.toml [PROJECT.toml …] [--force] [--only STEP …] [--workers N | --scheduler ADDRESS]
[--refine-chunk K]``:
batch projects (bimloc_addon/project.py), serially here or on Dask workers (project_batch.py)."""

from __future__ import annotations

from pathlib import Path

# reads back what it wrote: no command-wide output transaction (cli.run_command)
OUTPUT_TRANSACTION = False


def add_arguments(p):
    p.add_argument("project", nargs="+", help="project file(s) (TOML): [project], [[step]], [[sequence]]")
    p.add_argument("--force", action="store_true", help="run every step, even those that are up to date")
    p.add_argument(
        "--only",
        action="append",
        metavar="STEP",
        help="run only this step (its command, or its label like 02-camera-info); repeatable",
    )
    p.add_argument("--workers", type=int, metavar="N",
                   help="run on an embedded Dask LocalCluster of N worker processes (one thread each)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on an existing Dask cluster, e.g. tcp://host:8786 (workers import bimloc_addon)")
    p.add_argument("--refine-chunk", type=int, metavar="K",
                   help="with --workers/--scheduler: split each refine step into tasks of K keyframes, "
                   "merged into the outputs a serial run writes (default: one task per refine step)")
    p.add_argument("--batch-out", metavar="DIR", default="out/batch",
                   help="with --workers/--scheduler: BATCH.json and batch.html here (default out/batch)")


def _print_summary(summary: dict) -> None:
    print(f"\nBIMLoc project {summary['name']} — outputs under {summary['out']}")
    for s in summary["steps"]:
        seconds = f"{s['seconds']:7.1f} s" if "seconds" in s else ""
        print(f"  {s['label']:<24} {s['status']:<8} {seconds}")
        if s.get("error"):
            print(f"    {s['error']}")
    for key in ("blend", "report"):
        if key in summary:
            print(f"  {key}: {summary[key]}")


def run(args, blender) -> int:
    from ..errors import InputError

    if args.workers is None and args.scheduler is None:
        from ..project import run_project

        if args.refine_chunk is not None:
            raise InputError("--refine-chunk splits refine steps across Dask workers: add --workers N or "
                             "--scheduler ADDRESS")
        if len(args.project) > 1:
            raise InputError("several projects run on Dask workers: add --workers N or --scheduler ADDRESS")
        _print_summary(run_project(args.project[0], force=args.force, only=args.only, blender=blender))
        return 0
    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers {args.workers}: expected 1 or more")
    if args.refine_chunk is not None and args.refine_chunk < 1:
        raise InputError(f"--refine-chunk {args.refine_chunk}: expected 1 or more keyframes")
    from ..project_batch import run_batch
    from ..report.batch_page import write_batch_page

    summaries = run_batch(args.project, workers=args.workers, scheduler=args.scheduler,
                          force=args.force, only=args.only, refine_chunk=args.refine_chunk)
    for summary in summaries:
        _print_summary(summary)
    page = write_batch_page(Path(args.batch_out), summaries)
    print(f"\nbatch page: {page}")
    failed = [s["name"] for s in summaries if s.get("status") == "failed"]
    if failed:
        print(f"bimloc run: {len(failed)} of {len(summaries)} project(s) failed: {', '.join(failed)}")
        return 1
    return 0
