"""Report and project operators, and the .blend the batch runner saves.

``bimloc.write_report`` writes the HTML report of a results folder (the project's out folder, else the
preferences' report folder); ``bimloc.run_project`` runs the scene's project file in this Blender (its
step function ``run_project_step`` is what the batch runner and tests call).
"""

from __future__ import annotations

import json
from pathlib import Path

import bpy
from bpy.props import BoolProperty, StringProperty

from ..bimloc_addon.errors import BimlocError
from ..panels import state


def _figures_of(outputs: list[str]) -> dict:
    """Top-level numbers of the first JSON output (RESULT.json, REPORT.json, ...): the step's figures."""
    for out in outputs:
        p = Path(out)
        if p.suffix == ".json" and p.is_file():
            try:
                data = json.loads(p.read_text(encoding="utf-8"))
            except ValueError:
                continue
            if isinstance(data, dict):
                return {
                    k: v for k, v in data.items() if isinstance(v, int | float) and not isinstance(v, bool)
                }
    return {}


def record_project_states(scene, summary: dict, workflow_step: dict) -> None:
    """Set each sidebar step's state from a project run (PROJECT.json summary)."""
    for s in summary.get("steps", []):
        step = workflow_step.get(s.get("command"))
        if step is None:
            continue
        figures = {"seconds": round(float(s.get("seconds", 0.0)), 2), **_figures_of(s.get("outputs", []))}
        if s.get("status") == "failed":
            state.set_step_state(scene, step, "failed", figures, s.get("error", ""))
        else:
            state.set_step_state(scene, step, "done", figures, f"{s.get('label')}: {s.get('status')}")


def save_project_blend(path, summary: dict, workflow_step: dict) -> Path:
    """Record the project's step states in the current scene and save it as ``path`` (a copy)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scene = bpy.context.scene
    record_project_states(scene, summary, workflow_step)
    scene.bimloc.project_path = summary.get("project", "")
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


def _thresholds(context) -> tuple[float, float]:
    from ..panels.preferences import preferences

    prefs = preferences(context)
    return (prefs.error_good_m, prefs.error_bad_m) if prefs is not None else (0.05, 0.30)


def results_dir(context) -> Path | None:
    """The folder whose results the report shows: the scene project's out folder, else None."""
    from ..bimloc_addon.project import load_project

    path = context.scene.bimloc.project_path
    if not path:
        return None
    return load_project(bpy.path.abspath(path)).out


class BIMLOC_OT_write_report(bpy.types.Operator):
    """Write the HTML report (plots of errors, timings, trajectories, composites) of the results folder"""

    bl_idname = "bimloc.write_report"
    bl_label = "Write Report"
    bl_options = {"REGISTER"}

    results: StringProperty(
        name="Results folder",
        subtype="DIR_PATH",
        description="Folder of step outputs (default: the scene's project out folder)",
    )
    out: StringProperty(
        name="Report folder",
        subtype="DIR_PATH",
        description="Where report.html goes (default: preferences' report folder)",
    )

    def execute(self, context):
        from ..bimloc_addon.report import write_report
        from ..panels.preferences import preferences

        try:
            results = Path(bpy.path.abspath(self.results)) if self.results else results_dir(context)
            if results is None:
                raise BimlocError(
                    "no results folder: set the project file in the BIMLoc panel or pass results"
                )
            prefs = preferences(context)
            out = self.out or (prefs.report_dir if prefs is not None else "") or str(results / "report")
            good, bad = _thresholds(context)
            path = write_report(results, Path(bpy.path.abspath(out)), good_m=good, bad_m=bad)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        context.scene["bimloc_report"] = str(path)
        self.report({"INFO"}, f"report written: {path}")
        return {"FINISHED"}


def run_project_step(context, path: str, force: bool = False) -> dict:
    """Run a project file in this process and record its step states in the scene."""
    from ..bimloc_addon.project import WORKFLOW_STEP, run_project

    summary = run_project(path, force=force)
    record_project_states(context.scene, summary, WORKFLOW_STEP)
    return summary


class BIMLOC_OT_run_project(bpy.types.Operator):
    """Run the scene's project file (steps that are up to date are skipped), then write its report"""

    bl_idname = "bimloc.run_project"
    bl_label = "Run Project"
    bl_options = {"REGISTER"}

    force: BoolProperty(name="Force", default=False, description="Run every step, even up-to-date ones")

    def execute(self, context):
        path = context.scene.bimloc.project_path
        if not path:
            self.report({"ERROR"}, "no project file: set Project in the BIMLoc panel")
            return {"CANCELLED"}
        try:
            summary = run_project_step(context, bpy.path.abspath(path), self.force)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        ran = sum(s["status"] == "ran" for s in summary["steps"])
        self.report(
            {"INFO"}, f"project {summary['name']}: {ran} steps ran, {len(summary['steps']) - ran} up to date"
        )
        return {"FINISHED"}


classes = (BIMLOC_OT_write_report, BIMLOC_OT_run_project)
