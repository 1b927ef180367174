"""Shared fixtures. Blender tests use the real bpy module with the add-on enabled from this checkout."""

import ast
import atexit
import inspect
import os
import re
import shutil
import sys
import tempfile
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED_DATA = (ROOT.parent / "shared" / "data").resolve()
# Keep Blender's user configuration out of the user's home (must be set before bpy is imported).
if "BLENDER_USER_RESOURCES" not in os.environ:
    _user_resources = tempfile.mkdtemp(prefix="bimloc-blender-user-")
    os.environ["BLENDER_USER_RESOURCES"] = _user_resources
    atexit.register(shutil.rmtree, _user_resources, True)
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


# Fixtures that need the bpy module; a test whose fixture closure holds one of them is a Blender test.
BPY_FIXTURES = frozenset({"addon", "bpy_scene", "blender_python", "synth_corridor_small", "synth_cctv_small"})
# Source that needs bpy: importing it, or loading the Blender layer through the front door's bridge.
_BPY_SOURCE = re.compile(r"^\s*(import bpy\b|from bpy\b)|\bblender_(tools|layer)\(", re.M)


def _source(obj) -> str:
    try:
        return inspect.getsource(obj)
    except (OSError, TypeError):
        return ""


@cache
def _module_needs_bpy(path: str) -> tuple[bool, frozenset]:
    """(the module imports bpy at its top level, names of its top-level functions whose body needs bpy,
    directly or through another such function)."""
    tree = ast.parse(Path(path).read_text(encoding="utf-8"))
    top = any(isinstance(n, ast.Import) and any(a.name.split(".")[0] == "bpy" for a in n.names)
              or isinstance(n, ast.ImportFrom) and (n.module or "").split(".")[0] == "bpy" for n in tree.body)
    text = Path(path).read_text(encoding="utf-8")
    funcs = {n.name: ast.get_source_segment(text, n) or ""
             for n in tree.body if isinstance(n, ast.FunctionDef)}
    needing = {name for name, src in funcs.items() if _BPY_SOURCE.search(src)}
    grown = True
    while grown:  # helpers calling helpers that need bpy
        more = {name for name, src in funcs.items() if name not in needing
                and any(re.search(rf"\b{h}\(", src) for h in needing)}
        needing |= more
        grown = bool(more)
    return top, frozenset(needing)


def _needs_bpy(item) -> bool:
    if BPY_FIXTURES & set(getattr(item, "fixturenames", ())):
        return True
    path = getattr(getattr(item, "module", None), "__file__", None)
    if path is None:
        return False
    top, helpers = _module_needs_bpy(path)
    info = getattr(item, "_fixtureinfo", None)
    funcs = [getattr(item, "function", None)]
    funcs += [d.func for defs in (info.name2fixturedefs.values() if info else ()) for d in defs]
    for src in map(_source, funcs):
        if _BPY_SOURCE.search(src) or any(re.search(rf"\b{h}\(", src) for h in helpers):
            return True
    return top


def pytest_collection_modifyitems(config, items):
    """Mark every test that needs bpy ``blender`` (``-m "not blender"`` then runs without bpy, and the LTS
    run's ``-m blender`` covers them all): a bpy fixture in its closure (BPY_FIXTURES), or its function, a
    fixture it uses or a module helper it calls imports bpy or loads the Blender layer, or its module
    imports bpy at the top."""
    for item in items:
        if _needs_bpy(item):
            item.add_marker(pytest.mark.blender)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data beside the checkout; tests that need it skip when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real test data not found at {SHARED_DATA} (only present in the development workspace)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def synth_corridor_small(tmp_path_factory) -> Path:
    """``synth --preset corridor --small --seed 0`` written once per test session (renders with bpy)."""
    from bimloc_addon.blender_bridge import blender_tools
    from bimloc_addon.synth.presets import generate

    out = tmp_path_factory.mktemp("synth_corridor_small")
    generate("corridor", out, seed=0, small=True, render_views=blender_tools().render_views)
    return out


@pytest.fixture(scope="session")
def synth_cctv_small(tmp_path_factory) -> Path:
    """``synth --preset cctv --small --seed 0`` (960x540, 4 frames) written once per test session (bpy)."""
    from bimloc_addon.blender_bridge import blender_tools
    from bimloc_addon.synth.presets import generate

    out = tmp_path_factory.mktemp("synth_cctv_small")
    generate("cctv", out, seed=0, small=True, render_views=blender_tools().render_views)
    return out


@pytest.fixture(scope="session")
def blender_python() -> str:
    """The interpreter that runs ``batch.py`` as Blender would: this one, with the bpy module."""
    return sys.executable


@pytest.fixture(scope="session")
def addon():
    """The add-on enabled in the bpy module; returns its package module."""
    from bimloc_addon.blender_bridge import blender_layer

    return blender_layer()


@pytest.fixture
def bpy_scene(addon):
    """An empty scene: every object, mesh, camera, collection, material and image removed and the
    add-on's scene settings reset (a factory reset would disable the add-on, see ENVIRONMENT.md)."""
    import bpy

    for coll in (bpy.data.objects, bpy.data.meshes, bpy.data.cameras, bpy.data.collections,
                 bpy.data.materials, bpy.data.images, bpy.data.curves, bpy.data.pointclouds):
        for block in list(coll):
            if block.name != "Render Result":
                coll.remove(block)
    scene = bpy.context.scene
    for key in list(scene.keys()):
        if key.startswith("bimloc_"):
            del scene[key]
    for prop in ("bimloc", "bimloc_steps"):  # registered settings and workflow states back to defaults
        if hasattr(scene, prop):
            scene.property_unset(prop)
    return scene
