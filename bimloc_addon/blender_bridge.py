"""The front door's way into the Blender layer: the one place outside ``operators/`` and ``panels/`` that
loads them, used only by the front doors (``cli.main``, ``batch.py``, a Dask worker's task entry).

``BlenderTools`` is what the engine asks of Blender, handed to engine functions as arguments (a renderer,
an IFC-to-.blend import, a .blend writer): the engine never reaches up. ``blender_tools()`` gives the front
door such tools that load the Blender layer on first use, once per process, so a command that needs
Blender only sometimes (``render-keyframes --engine fast``) never loads bpy. The add-on builds them
(its ``engine_tools()``); inside Blender the operators hand those to the engine themselves.

``blender_layer()`` imports bpy and enables this checkout's add-on in the running process (real Blender
or the bpy module), reusing an already enabled copy. The add-on's own ``bimloc_addon`` subpackage is
aliased to the engine already imported here, so there is one engine (one set of classes and errors).
"""

from __future__ import annotations

import atexit
import dataclasses
import functools
import importlib
import importlib.abc
import importlib.util
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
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


def _drop_inherited_scripts_paths() -> None:
    """Before bpy is first imported: drop sys.path folders holding Blender's scripts-side ``bpy`` package.

    A process spawned by one that had imported the bpy module (a Dask or multiprocessing worker) inherits
    its sys.path, where ``bpy/<version>/scripts/modules`` would shadow the bpy module itself
    (``No module named '_bpy'``); importing bpy adds those folders again."""
    if "bpy" not in sys.modules:
        def scripts_side(p: str) -> bool:
            return (Path(p) / "bpy" / "__init__.py").is_file() and (Path(p) / "bpy_extras").is_dir()

        sys.path[:] = [p for p in sys.path if not scripts_side(p)]


def blender_layer():
    """Enable the add-on from this checkout in the running bpy and return its package module."""
    _drop_inherited_scripts_paths()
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


@dataclasses.dataclass(frozen=True)
class BlenderTools:
    """What the engine asks of the Blender layer; each a plain function of engine data.

    ``render_views(meshes, intrinsics, poses, out_paths, engine=, samples=, …)``: Workbench/Cycles views
    (``operators/blender_render.py``); ``import_to_blend(ifc, blend, skip_classes, storeys,
    merge_per_storey, progress=)``: the IFC import written to a .blend, returns its report
    (``operators/import_ifc.py``); ``save_project_blend(path, summary, workflow_step)``: a project's
    .blend with the sidebar's step states (``operators/report.py``)."""

    render_views: Callable
    import_to_blend: Callable
    save_project_blend: Callable


@functools.cache
def _loaded_tools() -> BlenderTools:
    return blender_layer().engine_tools()


def _on_first_use(name: str) -> Callable:
    def call(*args, **kwargs):
        return getattr(_loaded_tools(), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    return call


def blender_tools() -> BlenderTools:
    """The front door's tools: each loads the Blender layer on its first call (once per process)."""
    return BlenderTools(**{f.name: _on_first_use(f.name) for f in dataclasses.fields(BlenderTools)})
