"""Projects in Blender: the run writes a .blend whose sidebar shows each step's state; the panel's
report and project buttons work."""

import json
import re
import textwrap

import pytest

from bimloc_addon.blender_bridge import blender_tools

pytestmark = pytest.mark.blender

PROJECT = """
[project]
name = "cams"
out = "out"
blend = "cams.blend"

[[step]]
run = "camera-info"
width = 640
height = 480
hfov-deg = 60.0
out = "K.json"
"""


def test_project_writes_blend_with_step_states(bpy_scene, addon, tmp_path):
    import bpy

    from bimloc_addon.project import run_project

    path = tmp_path / "p.toml"
    path.write_text(textwrap.dedent(PROJECT))
    summary = run_project(path, blender=blender_tools())
    blend = tmp_path / "out" / "cams.blend"
    assert summary["blend"] == str(blend) and blend.is_file()
    st = addon.panels.state
    state, figures, message = st.get_step_state(bpy_scene, "capture")
    assert state == "done" and figures["width"] == 640 and "01-camera-info: ran" == message
    assert bpy_scene.bimloc.project_path == str(path)
    # The saved file holds the same state.
    with bpy.data.libraries.load(str(blend)) as (src, dst):
        dst.scenes = list(src.scenes)
    saved = [s for s in dst.scenes if s is not None][0]
    assert saved.bimloc_steps.capture.state == "DONE"
    bpy.data.scenes.remove(saved)
    for step in st.STEP_IDS:
        st.set_step_state(bpy_scene, step, "not_run", {})


def test_panel_buttons_run_project_and_write_report(bpy_scene, tmp_path):
    import bpy

    path = tmp_path / "p.toml"
    path.write_text(textwrap.dedent(PROJECT).replace('blend = "cams.blend"', "report = false"))
    bpy_scene.bimloc.project_path = str(path)
    assert bpy.ops.bimloc.run_project() == {"FINISHED"}
    assert json.loads((tmp_path / "out" / "PROJECT.json").read_text())["steps"][0]["status"] == "ran"
    assert bpy.ops.bimloc.write_report(out=str(tmp_path / "rep")) == {"FINISHED"}
    page = (tmp_path / "rep" / "report.html").read_text()
    assert re.search(r'Plotly\.newPlot\(\s*"plot-time_per_stage"', page)
    assert bpy_scene["bimloc_report"] == str(tmp_path / "rep" / "report.html")
    bpy_scene.bimloc.project_path = ""
    with pytest.raises(RuntimeError, match="no results folder"):
        bpy.ops.bimloc.write_report()


def test_modal_step_function_runs_one_step_per_call(bpy_scene, addon, tmp_path):
    import bpy

    from bimloc_addon.project import ProjectRun

    path = tmp_path / "p.toml"
    two = PROJECT.replace('blend = "cams.blend"', "report = false") + (
        '\n[[step]]\nrun = "camera-info"\nfile = "{out}/K.json"\nout = "K2.json"\n'
    )
    path.write_text(textwrap.dedent(two))
    run = ProjectRun(path, blender=blender_tools())
    step = addon.operators.report.run_project_step
    assert step(bpy.context, run) is True
    assert run.done == 1 and not (tmp_path / "out" / "K2.json").exists()
    assert step(bpy.context, run) is True and (tmp_path / "out" / "K2.json").is_file()
    assert step(bpy.context, run) is False  # finished: states recorded
    assert addon.panels.state.get_step_state(bpy_scene, "capture")[0] == "done"
    for s in addon.panels.state.STEP_IDS:
        addon.panels.state.set_step_state(bpy_scene, s, "not_run", {})
