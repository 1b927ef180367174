"""Registering and unregistering the add-on twice in one process leaves nothing behind."""

import pytest

pytestmark = pytest.mark.blender


def _bimloc_state():
    import bpy

    ops = sorted(dir(bpy.ops.bimloc))
    types = sorted(t for t in dir(bpy.types) if t.startswith("BIMLOC_"))
    props = hasattr(bpy.types.Scene, "bimloc")
    return ops, types, props


def test_register_unregister_twice(addon):
    ops, types, props = _bimloc_state()
    assert "add_camera" in ops and "BIMLOC_PT_main" in types and props
    for _ in range(2):
        addon.unregister()
        assert _bimloc_state() == ([], [], False)
        addon.register()
        assert _bimloc_state() == (ops, types, props)
