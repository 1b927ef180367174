"""Shared fixtures. Blender tests use the real bpy module with the add-on enabled from this checkout."""

import atexit
import os
import shutil
import sys
import tempfile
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
