"""The batch CLI: ``python -m bimloc_addon <command> …`` and ``blender -b --python batch.py -- <command> …``.

Each command lives in its own module of ``commands/`` with ``add_arguments(p)`` (its options, declared once:
``options.py``) and ``run(args) -> int``; modules are imported only when their command runs, so ``--help``
is instant and plain commands never load bpy.

This is the front door to Blender: a command marked ``blender`` in ``COMMANDS`` is run as
``run(args, blender)`` with ``blender_bridge.blender_tools()`` (the Blender layer, loaded on first use,
once); the engine below gets from it only the functions it needs, as arguments.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import traceback
from typing import NamedTuple

from .errors import OutputError, describe
from .options import command_options


class Command(NamedTuple):
    module: str  # relative to this package: commands/<name, "-" as "_">.py
    help: str  # one line
    blender: bool = False  # run(args, blender): handed the Blender layer's tools (blender_bridge)


def _command(name: str, help_: str, blender: bool = False) -> tuple[str, Command]:
    return name, Command(f".commands.{name.replace('-', '_')}", help_, blender)


COMMANDS: dict[str, Command] = dict([
    _command("demo", "run the whole pipeline on the built-in synthetic scene", blender=True),
    _command("run", "run a batch project (TOML: inputs and steps); steps that are fresh are skipped",
             blender=True),
    _command("synth", "write a synthetic scene with ground truth (presets: corridor, cctv, large)",
             blender=True),
    _command("camera-info", "read intrinsics (JSON, OpenCV/ROS YAML, FOVs) and print them as JSON"),
    _command("import-ifc", "IFC into a .blend: an object per product, collections by storey", blender=True),
    _command("bim-map", "sample an IFC into a localization map (points, normals, element per point)"),
    _command("evaluate", "ATE/RPE of a trajectory against a reference, as evo computes them"),
    _command("align", "align a cloud to a BIM map: point pairs, ICP, global registration"),
    _command("detect-vps", "line segments and the three Manhattan vanishing points of an image"),
    _command("place-objects", "place a fixed camera's detections on the BIM floor (OBJECTS.csv)"),
    _command("localize-lidar", "track LiDAR scans in the BIM map; deviations per element, BCF topics"),
    _command("render-keyframes", "BIM views at poses: raycast (depth, normals, ids, edges)", blender=True),
    _command("refine", "correct rough camera poses against the BIM from their keyframes"),
])


def _usage() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name.ljust(width)}  {c.help}" for name, c in COMMANDS.items())
    return ("usage: python -m bimloc_addon <command> [options]\n"
            "       blender -b --python bimloc_addon/batch.py -- <command> [options]\n\n"
            f"commands:\n{rows}\n\nRun '<command> --help' for its options.")


# Options that name files a command writes: ``out``, ``*_out`` and these (projects use the same rule).
OUTPUT_OPTIONS = {"out", "report", "deviations", "bcf", "colmap", "blend"}


def is_output(dest: str) -> bool:
    return dest in OUTPUT_OPTIONS or dest.endswith("_out")


def check_outputs(args: argparse.Namespace) -> None:
    """Refuse, before any work, an output that is one of the command's inputs (it would be overwritten)
    or that two outputs share."""
    outputs, inputs = {}, {}
    for dest, value in vars(args).items():
        if not isinstance(value, str) or not value:
            continue
        (outputs if is_output(dest) else inputs)[dest] = value
    seen: dict[str, str] = {}
    for dest, value in outputs.items():
        real = os.path.realpath(value)
        for in_dest, in_value in inputs.items():
            if os.path.exists(in_value) and os.path.realpath(in_value) == real and not os.path.isdir(real):
                raise OutputError(f"--{dest.replace('_', '-')} {value} is the input --{in_dest.rstrip('_')}"
                                  f": refusing to overwrite an input")
        if real in seen:
            raise OutputError(f"--{dest.replace('_', '-')} and --{seen[real].replace('_', '-')} name the "
                              f"same file {value}")
        seen[real] = dest


# Number options that only make sense above zero (metres, Hz, points per m², depth units per metre).
POSITIVE_OPTIONS = {"density", "voxel", "global_voxel", "map_spacing", "rate", "depth_scale", "hfov_deg",
                    "vfov_deg", "dfov_deg", "smoothing"}


def check_numbers(args: argparse.Namespace) -> None:
    """Every number option finite (argparse's float() takes 'nan' and 'inf'); some must be > 0."""
    from .errors import InputError

    for dest, value in vars(args).items():
        if isinstance(value, float) and not math.isfinite(value):
            raise InputError(f"--{dest.replace('_', '-')} must be a finite number, got {value}")
        if dest in POSITIVE_OPTIONS and isinstance(value, int | float) and value <= 0:
            raise InputError(f"--{dest.replace('_', '-')} must be > 0, got {value}")


def run_command(module, args: argparse.Namespace, blender=None) -> int:
    """A command's ``run`` with its outputs checked first and written as one transaction (all replaced at
    the end, or none). Commands that read back what they wrote (``run``, ``demo``, ``synth``) set
    ``OUTPUT_TRANSACTION = False``: their own steps are atomic file by file (``run``: step by step).
    ``blender``: the Blender layer's tools, for a command marked ``blender`` (``run(args, blender)``)."""
    from .fileio import output_transaction

    check_numbers(args)
    check_outputs(args)

    def call() -> int:
        return int((module.run(args) if blender is None else module.run(args, blender)) or 0)

    if not getattr(module, "OUTPUT_TRANSACTION", True):
        return call()
    with output_transaction():
        return call()


def main(argv: list[str] | None = None) -> int:
    """Run one command; every error becomes one ``bimloc <command>: error: …`` line (``--debug`` anywhere
    in the arguments, or BIMLOC_DEBUG=1, prints the traceback too)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv or os.environ.get("BIMLOC_DEBUG") == "1"
    argv = [a for a in argv if a != "--debug"]
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"bimloc: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    command = COMMANDS[name]
    try:
        module = importlib.import_module(command.module, __package__)
    except ImportError as exc:  # a dependency missing from this Python
        print(f"bimloc {name}: error: cannot load the command ({exc})", file=sys.stderr)
        return 1
    args = command_options(module).parser(f"bimloc {name}", command.help).parse_args(rest)
    try:
        return run_command(module, args, blender_tools() if command.blender else None)
    except KeyboardInterrupt:
        print(f"bimloc {name}: interrupted", file=sys.stderr)
        return 130
    except (Exception, SystemError) as exc:  # the one top-level guard: no traceback unless --debug
        if debug:
            traceback.print_exc()
        print(f"bimloc {name}: error: {describe(exc)}", file=sys.stderr)
        return 1


def blender_tools():
    """The Blender layer's tools for a command marked ``blender`` (the layer loads on first use)."""
    from .blender_bridge import blender_tools as tools

    return tools()


def worker_task(function_name: str, *args):
    """A Dask worker's front door: ``project_batch.<function_name>(*args, blender)``, the worker's own
    Blender tools (loaded there on first use)."""
    from . import project_batch

    return getattr(project_batch, function_name)(*args, blender_tools())
