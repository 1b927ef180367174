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
    """Top-level (and ``summary``) numbers of the first JSON output (RESULT.json, REPORT.json, ...)."""
    for out in outputs:
        p = Path(out)
        if p.suffix == ".json" and p.is_file():
            try:
                data = json.loads(p.read_text(encoding="utf-8"))
            except ValueError:
                continue
            if isinstance(data, dict):
                table = {**data, **data["summary"]} if isinstance(data.get("summary"), dict) else data
                return {
                    k: v for k, v in table.items() if isinstance(v, int | float) and not isinstance(v, bool)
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


def _project_files(summary: dict) -> tuple[str | None, str | None, list[str]]:
    """(first IFC model, first intrinsics file, TUM trajectories written) named by a project's steps."""
    from ..bimloc_addon.report import is_tum_file

    model = intrinsics = None
    trajectories = []
    for s in summary.get("steps", []):
        argv = s.get("argv", [])
        for flag, value in zip(argv, argv[1:], strict=False):
            if flag == "--model" and value.lower().endswith(".ifc") and model is None:
                model = value
            if flag == "--intrinsics" and intrinsics is None:
                intrinsics = value
        trajectories += [o for o in s.get("outputs", []) if Path(o).is_file() and is_tum_file(Path(o))]
    return model, intrinsics, trajectories


def _import_results(scene, summary: dict) -> list[str]:
    """Headless only: the project's model and the trajectories it wrote, through the import operators.
    Returns what could not be imported (the .blend is saved either way)."""
    model, intrinsics, trajectories = _project_files(summary)
    if intrinsics:
        scene.bimloc.intrinsics_path = intrinsics
    problems = []
    calls = ([("import_ifc", {"filepath": model, "modal": False})] if model else []) + [
        ("import_trajectory", {"filepath": t}) for t in trajectories
    ]
    for name, kwargs in calls:
        if not hasattr(bpy.types, f"BIMLOC_OT_{name}"):
            problems.append(f"{name}: operator not available")
            continue
        try:
            getattr(bpy.ops.bimloc, name)(**kwargs)
        except RuntimeError as exc:  # the operator reported an error
            problems.append(f"{name} {kwargs['filepath']}: {exc}")
            continue
        if name == "import_ifc" and state.get_step_state(scene, "model")[0] == "not_run":
            state.set_step_state(scene, "model", "done", {}, f"imported {Path(model).name}")
    return problems


def save_project_blend(path, summary: dict, workflow_step: dict) -> Path:
    """Record the project's step states in the current scene and save it as ``path`` (a copy).

    Run headless (``python -m bimloc_addon run``, ``blender -b``), the project's IFC model and the
    trajectories its steps wrote are imported first; from the sidebar the open scene is saved as it is.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scene = bpy.context.scene
    if bpy.app.background:
        summary["blend_problems"] = _import_results(scene, summary)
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
    open_report: BoolProperty(name="Open", default=True, description="Open the report in the web browser")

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
        if self.open_report and not bpy.app.background:
            bpy.ops.wm.url_open(url=path.as_uri())
        return {"FINISHED"}


def run_project_step(context, run) -> bool:
    """Run the next step of a ``ProjectRun``; at the end write its .blend/report and record the step
    states in the scene. Returns True while steps remain."""
    from ..bimloc_addon.project import WORKFLOW_STEP

    if run.next_step() is not None:
        return True
    record_project_states(context.scene, run.finish(), WORKFLOW_STEP)
    return False


class BIMLOC_OT_run_project(bpy.types.Operator):
    """Run the scene's project file (steps that are up to date are skipped), then write its report.
    From the sidebar it runs one step per timer tick with progress; Esc stops after the current step"""

    bl_idname = "bimloc.run_project"
    bl_label = "Run Project"
    bl_options = {"REGISTER"}

    force: BoolProperty(name="Force", default=False, description="Run every step, even up-to-date ones")

    def _start(self, context):
        from ..bimloc_addon.project import ProjectRun
        from ..panels.preferences import preferences
        from . import engine_tools

        path = context.scene.bimloc.project_path
        if not path:
            raise BimlocError("no project file: set Project in the BIMLoc panel")
        self._path = bpy.path.abspath(path)
        prefs = preferences(context)
        self._scheduler = prefs.scheduler_address.strip() if prefs is not None else ""
        self._refine_chunk = (prefs.refine_chunk or None) if prefs is not None else None
        self._run = None if self._scheduler else ProjectRun(self._path, self.force, blender=engine_tools())

    def _remote_finished(self, context, summaries) -> set:
        from ..bimloc_addon.project import WORKFLOW_STEP

        (summary,) = summaries
        record_project_states(context.scene, summary, WORKFLOW_STEP)
        failed = [s for s in summary["steps"] if s["status"] in ("failed", "blocked")]
        if summary.get("status") != "done":
            message = failed[0].get("error", "") if failed else summary.get("error", "")
            self.report({"ERROR"}, f"project {summary['name']} {summary.get('status')}: {message}")
            return {"CANCELLED"}
        ran = sum(s["status"] == "ran" for s in summary["steps"])
        self.report({"INFO"}, f"project {summary['name']} on {self._scheduler}: {ran} steps ran, "
                              f"{len(summary['steps']) - ran} up to date")
        return {"FINISHED"}

    def _finished(self, context) -> set:
        summary = self._run.summary
        ran = sum(s["status"] == "ran" for s in summary["steps"])
        self.report(
            {"INFO"}, f"project {summary['name']}: {ran} steps ran, {len(summary['steps']) - ran} up to date"
        )
        return {"FINISHED"}

    def execute(self, context):
        try:
            self._start(context)
            if self._scheduler:
                from ..bimloc_addon.project_batch import run_batch

                summaries = run_batch([self._path], scheduler=self._scheduler, force=self.force,
                                      refine_chunk=self._refine_chunk, echo=lambda _text: None)
                return self._remote_finished(context, summaries)
            while run_project_step(context, self._run):
                pass
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return self._finished(context)

    def invoke(self, context, event):
        try:
            self._start(context)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.1 if self._run else 0.5, window=context.window)
        if self._run is None:  # on the scheduler: a thread waits for the tasks, the timer shows progress
            from ..bimloc_addon.project_batch import BackgroundBatch

            self._batch = BackgroundBatch([self._path], scheduler=self._scheduler, force=self.force,
                                          refine_chunk=self._refine_chunk)
        wm.progress_begin(0, self._run.total if self._run else 100)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def _end(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)

    def modal(self, context, event):
        if self._run is None:
            return self._modal_remote(context, event)
        if event.type == "ESC":
            self._end(context)
            self.report({"WARNING"}, f"project stopped after {self._run.done} of {self._run.total} steps")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            more = run_project_step(context, self._run)
        except BimlocError as exc:
            self._end(context)
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        context.window_manager.progress_update(self._run.done)
        context.workspace.status_text_set(f"BIMLoc project: step {self._run.done}/{self._run.total}")
        if more:
            return {"RUNNING_MODAL"}
        self._end(context)
        return self._finished(context)


    def _modal_remote(self, context, event):
        batch = self._batch
        if event.type == "ESC":
            batch.cancel()
            self.report({"WARNING"}, "project cancelled: no further step is sent; running ones are stopped")
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        if batch.total:
            context.window_manager.progress_update(int(100 * batch.done / batch.total))
        context.workspace.status_text_set(f"BIMLoc project on {self._scheduler}: {batch.line}")
        if not batch.finished:
            return {"RUNNING_MODAL"}
        self._end(context)
        if batch.error:
            self.report({"ERROR"}, batch.error)
            return {"CANCELLED"}
        return self._remote_finished(context, batch.summaries)


classes = (BIMLOC_OT_write_report, BIMLOC_OT_run_project)
