"""Blender entry point: ``blender -b --python <extension dir>/bimloc_addon/batch.py -- <command> …``.

Takes the arguments after ``--`` (the same as ``python -m bimloc_addon``), runs the command in this
Blender process and exits with its status.
"""

import os
import sys


def _argv_after_dashes(argv):
    return argv[argv.index("--") + 1:] if "--" in argv else []


if __name__ == "__main__":
    import bpy  # noqa: F401  (present in Blender; the bpy module outside it)

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if root not in sys.path:
        sys.path.insert(0, root)
    from bimloc_addon.cli import main

    sys.exit(main(_argv_after_dashes(sys.argv)))
