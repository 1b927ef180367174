"""The one place where engine-side code (the CLI, synth rendering) reaches the Blender layer, lazily.

``blender_layer()`` imports bpy and enables this checkout's add-on in the running process (real Blender
or the bpy module), reusing an already enabled copy. The add-on's own ``bimloc_addon`` subpackage is
aliased to the engine already imported here, so there is one engine (one set of classes and errors).
"""

from __future__ import annotations

import atexit
import importlib
import importlib.abc
import importlib.util
import os
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
EXTENSION_ID = "bimloc"
DEV_REPO = "bimloc_dev"
_ENGINE = __package__  # 'bimloc_addon' (or its name inside an installed extension)


class _EngineAlias(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolve ``<addon>.bimloc_addon[.x]`` to the already imported engine ``bimloc_addon[.x]``."""

    def __init__(self, prefix: str):
        self.prefix = prefix

    def find_spec(self, fullname, path=None, target=None):
        if fullname == self.prefix or fullname.startswith(self.prefix + "."):
            return importlib.util.spec_from_loader(fullname, self)
        return None

    def create_module(self, spec):
        return importlib.import_module(_ENGINE + spec.name[len(self.prefix):])

    def exec_module(self, module):
        pass


def _enabled_addon():
    for name, mod in list(sys.modules.items()):
        if name.endswith("." + EXTENSION_ID) and name.startswith("bl_ext."):
            if Path(getattr(mod, "__file__", "") or "").resolve().parent == ROOT:
                return mod
    return None


def blender_layer():
    """Enable the add-on from this checkout in the running bpy and return its package module."""
    try:
        import bpy  # noqa: F401  (Blender or the bpy module must be importable here)
    except ImportError as exc:
        from .errors import InputError
        from .tbb import explain_bpy_import_error

        fix = explain_bpy_import_error(exc)
        if fix:
            raise InputError(fix) from None
        raise

    mod = _enabled_addon()
    if mod is not None:
        return mod
    import addon_utils

    module_name = f"bl_ext.{DEV_REPO}.{EXTENSION_ID}"
    if _ENGINE == "bimloc_addon":
        sys.meta_path.insert(0, _EngineAlias(f"{module_name}.bimloc_addon"))
    repo_dir = Path(tempfile.mkdtemp(prefix="bimloc-ext-"))
    os.symlink(ROOT, repo_dir / EXTENSION_ID)
    atexit.register(shutil.rmtree, repo_dir, True)  # removes the link, never the checkout it points to
    prefs = bpy.context.preferences.extensions
    repo = next((r for r in prefs.repos if r.module == DEV_REPO), None)
    if repo is None:
        repo = prefs.repos.new(name=DEV_REPO, module=DEV_REPO, custom_directory=str(repo_dir), source="USER")
    else:
        repo.custom_directory = str(repo_dir)
        repo.use_custom_directory = True
    addon_utils.enable(module_name, default_set=True, handle_error=_raise)
    return sys.modules[module_name]


def _raise(exc):
    raise exc
