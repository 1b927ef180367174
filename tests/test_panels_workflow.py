"""The whole workflow through bpy.ops on the small synthetic corridor, checking each panel's state.

Uses the ``synth_corridor_small`` fixture (a folder written by ``synth --preset corridor --small``).
"""

from pathlib import Path

import pytest

pytestmark = [pytest.mark.blender, pytest.mark.slow]


@pytest.fixture
def corridor(synth_corridor_small) -> Path:
    return Path(synth_corridor_small)


def _draw_states(addon, context) -> dict:
    """Each step panel's state line as the sidebar draws it."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("test_panels", Path(__file__).with_name("test_panels.py"))
    panels_test = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(panels_test)
    RecordingLayout = panels_test.RecordingLayout
    out = {}
    for step, cls in addon.panels.sidebar.STEP_PANELS.items():
        log = []
        holder = type(
            "PanelDraw", (), {"layout": RecordingLayout(log), "step": cls.step, "draw_step": cls.draw_step}
        )()
        cls.draw(holder, context)
        out[step] = log[0][1]
    return out


def test_whole_workflow(corridor, bpy_scene, addon, tmp_path):
    import bpy

    ops, st = bpy.ops.bimloc, addon.panels.state
    model, rough = str(corridor / "model.ifc"), str(corridor / "poses_rough.txt")
    intr = str(corridor / "intrinsics.json")
    bpy_scene.bimloc.intrinsics_path = intr
    assert _draw_states(addon, bpy.context) == dict.fromkeys(st.STEP_IDS, "Not run")

    assert ops.import_ifc(filepath=model, modal=False) == {"FINISHED"}
    assert ops.import_trajectory(filepath=rough) == {"FINISHED"}
    assert ops.render_keyframes(
        model_path=model,
        poses_path=rough,
        intrinsics_path=intr,
        out_dir=str(tmp_path / "keyframes"),
        engine="fast",
    ) == {"FINISHED"}
    assert ops.refine_poses(
        model_path=model,
        frames_dir=str(corridor),
        poses_path=rough,
        intrinsics_path=intr,
        depth_dir=str(corridor),
        out_dir=str(tmp_path / "refined"),
    ) == {"FINISHED"}
    refined = bpy.data.collections["Refined"]
    assert [o for o in refined.all_objects if o.type == "CAMERA"]

    assert ops.look_through(offset=1) == {"FINISHED"}
    assert bpy_scene.camera.name in refined.all_objects
    assert bpy_scene.camera.data.background_images[0].image is not None
    assert ops.write_report(results=str(tmp_path), out=str(tmp_path / "report")) == {"FINISHED"}
    assert (tmp_path / "report" / "report.html").is_file()

    states = _draw_states(addon, bpy.context)
    assert set(states.values()) <= {"Not run", "Done"}  # nothing failed or went stale on the way
    # Every step operator must record its state with panels.state.set_step_state when it finishes.
    missing = [step for step in ("model", "keyframes", "refine") if states[step] != "Done"]
    assert not missing, f"the operators of {missing} did not record their state with set_step_state"
