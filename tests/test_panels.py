"""The sidebar: every step panel is registered and draws against the scene, states update, preferences exist.

The bpy module has no window to draw into, so each panel's ``draw`` runs against a layout that records
what it was asked to draw and checks it against Blender's RNA: every ``prop`` names a real property of
its data, every ``operator`` is registered and every value set on its properties is one of them, every
icon is one of Blender's.
"""

import pytest

pytestmark = pytest.mark.blender

STEP_ORDER = ["model", "capture", "align", "keyframes", "refine", "lidar", "objects"]


def _check_icon(icon: str) -> None:
    import bpy

    icons = bpy.types.UILayout.bl_rna.functions["label"].parameters["icon"].enum_items.keys()
    assert icon in icons, f"no icon {icon!r} in this Blender"


class RecordingLayout:
    """Stands in for bpy.types.UILayout (which cannot be built outside a redraw); validates each call."""

    def __init__(self, log):
        self.log = log
        self.enabled = True
        self.alert = False

    def row(self, **_kw):
        return RecordingLayout(self.log)

    column = box = row

    def label(self, text="", icon="NONE"):
        _check_icon(icon)
        self.log.append(("label", text))

    def separator(self, **_kw):
        pass

    def prop(self, data, name, **_kw):
        assert name in data.bl_rna.properties, f"{data.bl_rna.identifier} has no property {name!r}"
        self.log.append(("prop", name))

    def operator(self, idname, text=None, icon="NONE", **_kw):
        import bpy

        _check_icon(icon)
        module, _, name = idname.partition(".")
        assert hasattr(bpy.types, f"{module.upper()}_OT_{name}"), f"unregistered operator {idname}"
        self.log.append(("operator", idname))
        return _OperatorProps(getattr(getattr(bpy.ops, module), name).get_rna_type().properties)


class _OperatorProps:
    def __init__(self, props):
        object.__setattr__(self, "_props", props)

    def __setattr__(self, name, value):
        assert name in self._props, f"operator has no property {name!r}"


def _draw(panel_cls, context):
    """Run ``panel_cls.draw`` with a recording layout (a Panel instance cannot be made outside a redraw)."""
    log = []
    holder = type("PanelDraw", (), {"layout": RecordingLayout(log), "step": getattr(panel_cls, "step", ""),
                                    "draw_step": getattr(panel_cls, "draw_step", None)})()
    panel_cls.draw(holder, context)
    return log


def test_step_panels_registered_in_order(addon):
    import bpy

    sidebar = addon.panels.sidebar
    assert list(sidebar.STEP_PANELS) == STEP_ORDER
    for step, cls in sidebar.STEP_PANELS.items():
        registered = getattr(bpy.types, cls.bl_idname)
        assert registered.bl_parent_id == "BIMLOC_PT_main" and registered.bl_category == "BIMLoc", step
    assert [c.bl_label for c in sidebar.STEP_PANELS.values()] == [
        "1 Model", "2 Capture", "3 Align", "4 Keyframes", "5 Refine", "6 LiDAR", "7 Objects"]


def test_every_panel_draws(bpy_scene, addon):
    import bpy

    sidebar = addon.panels.sidebar
    context = bpy.context
    for cls in sidebar.classes:
        log = _draw(cls, context)
        assert log, cls.__name__
    capture = _draw(sidebar.BIMLOC_PT_capture, context)
    assert ("operator", "bimloc.add_camera") in capture and ("prop", "intrinsics_path") in capture
    assert ("label", "Not run") in capture


def test_missing_operator_is_shown_not_available(addon):
    sidebar = addon.panels.sidebar
    assert sidebar.op_available("bimloc.add_camera")
    assert not sidebar.op_available("bimloc.no_such_operator")
    log = []
    assert sidebar.op_button(RecordingLayout(log), "bimloc.no_such_operator", text="Nope") is None
    assert log == [("label", "Nope: not available")]


def test_step_state_updates_and_marks_dependants_stale(bpy_scene, addon):
    import bpy

    st = addon.panels.state
    for step in STEP_ORDER:
        assert st.get_step_state(bpy_scene, step) == ("not_run", {}, "")
    st.set_step_state(bpy_scene, "keyframes", "done", {"keyframes": 12})
    st.set_step_state(bpy_scene, "refine", "done", {"median error (m)": 0.031, "frames": 12})
    st.set_step_state(bpy_scene, "objects", "failed", message="detections.json: no boxes")
    assert st.get_step_state(bpy_scene, "refine") == ("done", {"median error (m)": 0.031, "frames": 12}, "")
    # Aligning again makes keyframes (and through them refine) stale; objects do not depend on align.
    st.set_step_state(bpy_scene, "align", "done", {"ATE (m)": 0.12})
    assert st.get_step_state(bpy_scene, "keyframes")[0] == "stale"
    assert st.get_step_state(bpy_scene, "refine")[0] == "stale"
    assert st.get_step_state(bpy_scene, "objects")[0] == "failed"
    assert st.downstream("model") == ["align", "keyframes", "refine", "lidar", "objects"]
    log = _draw(addon.panels.sidebar.BIMLOC_PT_refine, bpy.context)
    assert ("label", "Stale") in log and ("label", "median error (m): 0.031") in log
    failed = _draw(addon.panels.sidebar.BIMLOC_PT_objects, bpy.context)
    assert ("label", "detections.json: no boxes") in failed
    with pytest.raises(KeyError, match="unknown BIMLoc step"):
        st.set_step_state(bpy_scene, "nope", "done")
    with pytest.raises(ValueError, match="expected one of"):
        st.set_step_state(bpy_scene, "model", "finished")
    for step in STEP_ORDER:
        st.set_step_state(bpy_scene, step, "not_run", {})


def test_preferences_hold_defaults(addon):
    import bpy

    prefs_mod = addon.panels.preferences
    assert prefs_mod.ADDON_ID == addon.__name__
    prefs = prefs_mod.preferences(bpy.context)
    assert prefs is not None
    assert prefs.keyframe_every == 10 and prefs.photo_opacity == pytest.approx(0.6)
    assert prefs.error_good_m < prefs.error_bad_m
    log = []
    prefs_mod.draw_preferences(RecordingLayout(log), prefs)
    assert ("prop", "report_dir") in log and any(t == "label" and "open3d" in v for t, v in log)


def test_main_panel_says_where_run_project_runs(bpy_scene, addon):
    import bpy

    sidebar, prefs = addon.panels.sidebar, addon.panels.preferences.preferences(bpy.context)
    assert not any(text.startswith("Runs on") for _kind, text in _draw(sidebar.BIMLOC_PT_main, bpy.context))
    prefs.scheduler_address, prefs.refine_chunk = "tcp://10.0.0.5:8786", 15
    try:
        labels = [text for kind, text in _draw(sidebar.BIMLOC_PT_main, bpy.context) if kind == "label"]
    finally:
        prefs.scheduler_address, prefs.refine_chunk = "", 0
    if addon.bimloc_addon.deps.optional_available("distributed"):
        assert "Runs on tcp://10.0.0.5:8786, refine 15 keyframes per task" in labels
    else:  # the bpy 4.2 and 5.2 test venvs have no Dask: the panel says how to install it
        assert f"Dask is not installed: {addon.bimloc_addon.deps.DASK_HINT}" in labels
