"""The batch CLI: ``python -m bimloc_addon <command> …`` and ``blender -b --python batch.py -- <command> …``.

Each command lives in its own module with ``add_arguments(parser)`` and ``run(args) -> int``; modules are
imported only when their command runs, so ``--help`` is instant and plain commands never load bpy.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import BimlocError

# name -> (module relative to this package, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": (".demo", "run the whole pipeline on the built-in synthetic scene"),
    "run": (".project_cli", "run a batch project (TOML: inputs and steps); steps that are fresh are skipped"),
    "synth": (".synth.cli", "write a synthetic scene with ground truth (presets: corridor, cctv, large)"),
    "camera-info": (".camera_cli", "read intrinsics (JSON, OpenCV/ROS YAML, FOVs) and print them as JSON"),
    "import-ifc": (".bim.import_cli", "IFC into a .blend: an object per product, collections by storey"),
    "bim-map": (".bim.map_cli", "sample an IFC into a localization map (points, normals, element per point)"),
    "evaluate": (".evaluate_cli", "ATE/RPE of a trajectory against a reference, as evo computes them"),
    "align": (".align_cli", "align a cloud to a BIM map: point pairs, ICP, global registration"),
    "detect-vps": (".vp.detect_cli", "line segments and the three Manhattan vanishing points of an image"),
    "place-objects": (".mapping.cli", "place a fixed camera's detections on the BIM floor (OBJECTS.csv)"),
    "localize-lidar": (".lidar.cli", "track LiDAR scans in the BIM map; deviations per element, BCF topics"),
    "render-keyframes": (".render.keyframes", "BIM views at poses: raycast (depth, normals, ids, edges)"),
    "refine": (".vp.refine_cli", "correct rough camera poses against the BIM from their keyframes"),
}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    rows = "\n".join(f"  {name.ljust(width)}  {help_}" for name, (_, help_) in COMMANDS.items())
    return ("usage: python -m bimloc_addon <command> [options]\n"
            "       blender -b --python bimloc_addon/batch.py -- <command> [options]\n\n"
            f"commands:\n{rows}\n\nRun '<command> --help' for its options.")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"bimloc: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name, help_ = COMMANDS[name]
    module = importlib.import_module(module_name, __package__)
    parser = argparse.ArgumentParser(prog=f"bimloc {name}", description=help_)
    module.add_arguments(parser)
    args = parser.parse_args(rest)
    try:
        return int(module.run(args) or 0)
    except BimlocError as exc:
        print(f"bimloc {name}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"bimloc {name}: interrupted", file=sys.stderr)
        return 130
