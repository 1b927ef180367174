"""Refine rough camera poses against the BIM from their keyframes (``bimloc.refine_poses``).

Creates a "Refined" camera collection beside "Rough" (both built first, linked last): one camera per
keyframe, carrying its photo as a camera background image and an overlay of its segments coloured by
vanishing point; custom properties ``bimloc_frame``, ``bimloc_image``, ``bimloc_vp_overlay``,
``bimloc_flagged``, ``bimloc_flag_reason``. Writes REFINED.txt, REPORT.json and the overlays to the
output folder. Modal with progress when invoked from the UI; ``execute`` (and the tests) run the same
``RefineJob.step`` in a loop.
"""

from __future__ import annotations

from pathlib import Path

import bpy
from bpy.props import EnumProperty, FloatProperty, StringProperty

from ..bimloc_addon.errors import BimlocError
from ..bimloc_addon.vp.overlay import write_overlay
from ..bimloc_addon.vp.refine_run import prepare, write_outputs
from ..panels.state import set_step_state
from . import convert

ROUGH, REFINED = "Rough", "Refined"


class RefineJob:
    """The engine run plus what the operator builds from it."""

    def __init__(self, op, scene):
        self.scene = scene
        out = op.out_dir or "//bimloc_refined"
        if out.startswith("//") and not bpy.data.filepath:  # unsaved file: beside the keyframes
            out = str(Path(bpy.path.abspath(op.frames_dir)) / out[2:])
        self.out = Path(bpy.path.abspath(out))
        self.run = prepare(bpy.path.abspath(op.model_path), bpy.path.abspath(op.frames_dir),
                           bpy.path.abspath(op.poses_path), bpy.path.abspath(op.intrinsics_path), op.method,
                           bpy.path.abspath(op.depth_dir) if op.depth_dir else None, op.depth_scale)
        self.alpha = op.photo_alpha

    def step(self) -> bool:
        """Refine the next keyframe; False when all are done."""
        if self.run.done:
            return False
        self.run.step()
        return not self.run.done

    def finish(self) -> tuple[int, int]:
        """Write the outputs and build and link the collections; returns (refined, flagged)."""
        self.out.mkdir(parents=True, exist_ok=True)
        from ..bimloc_addon.fileio import output_transaction

        with output_transaction():  # refined.txt, report.json, colmap/: all replaced or none
            _, report = write_outputs(self.run, self.out / "refined.txt", self.out / "report.json",
                                      self.out / "colmap")
        intr = self.run.refiner.intr
        pin = intr.pinhole()
        rough = bpy.data.collections.get(ROUGH)
        new_rough = rough is None
        if new_rough:
            rough = bpy.data.collections.new(ROUGH)
        refined = bpy.data.collections.new(REFINED)
        for i, res in enumerate(self.run.results):
            stem = Path(res.image).stem
            overlay = self.out / f"{stem}_vps.png"
            if res.segments is not None:
                write_overlay(overlay, res.segments, res.assignment, intr.width, intr.height)
            if new_rough:
                cam = convert.new_camera_object(f"rough_{stem}", pin, res.T_rough, self.scene, rough)
                cam["bimloc_frame"] = i
                cam["bimloc_image"] = res.image
            cam = convert.new_camera_object(f"refined_{stem}", pin, res.T_refined, self.scene, refined)
            cam["bimloc_frame"] = i
            cam["bimloc_image"] = res.image
            cam["bimloc_flagged"] = bool(res.flagged)
            cam["bimloc_flag_reason"] = res.reason or ""
            convert.add_camera_background(cam.data, convert.load_image(res.image), self.alpha, "bimloc_photo")
            if overlay.is_file():
                cam["bimloc_vp_overlay"] = str(overlay)
                convert.add_camera_background(cam.data, convert.load_image(str(overlay)), 1.0, "bimloc_vp")
        if new_rough:
            self.scene.collection.children.link(rough)
        old = bpy.data.collections.get(REFINED)
        if old is not None and old is not refined:
            for obj in list(old.objects):
                bpy.data.objects.remove(obj)
            bpy.data.collections.remove(old)
            refined.name = REFINED
        self.scene.collection.children.link(refined)
        s = report["summary"]
        return s["n_refined"], s["n_flagged"]


class BIMLOC_OT_refine_poses(bpy.types.Operator):
    """Correct rough camera poses against the BIM from their keyframes (vanishing points, edges, depth)"""

    bl_idname = "bimloc.refine_poses"
    bl_label = "Refine Camera Poses"
    bl_options = {"REGISTER", "UNDO"}

    model_path: StringProperty(name="IFC model", subtype="FILE_PATH")
    frames_dir: StringProperty(name="Keyframes", subtype="DIR_PATH",
                               description="rgb.txt or images named by their timestamp")
    poses_path: StringProperty(name="Rough poses (TUM)", subtype="FILE_PATH")
    intrinsics_path: StringProperty(name="Intrinsics", subtype="FILE_PATH")
    depth_dir: StringProperty(name="Depth (optional)", subtype="DIR_PATH")
    depth_scale: FloatProperty(name="Depth units per metre", default=1000.0, min=1e-6)
    method: EnumProperty(name="Method", items=[
        ("direct", "Direct", "rotation from VPs, translation from edges and depth"),
        ("seed", "Seed (paper)", "the paper's iterative correction")])
    out_dir: StringProperty(name="Output folder", subtype="DIR_PATH", default="//bimloc_refined")
    photo_alpha: FloatProperty(name="Photo opacity", default=0.6, min=0.0, max=1.0)

    _job = None
    _timer = None

    def _start(self, context) -> bool:
        if not self.intrinsics_path and context.scene.bimloc.intrinsics_path:
            self.intrinsics_path = context.scene.bimloc.intrinsics_path
        try:
            self._job = RefineJob(self, context.scene)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return False
        return True

    def _finish(self) -> set:
        scene = bpy.context.scene
        try:
            n_ok, n_flagged = self._job.finish()
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            set_step_state(scene, "refine", "failed", message=str(exc))
            return {"CANCELLED"}
        set_step_state(scene, "refine", "done", {"refined": n_ok, "flagged": n_flagged},
                       f"poses in {self._job.out}")
        self.report({"INFO"}, f"refined {n_ok} keyframes, {n_flagged} flagged (kept rough) -> "
                              f"{self._job.out}")
        return {"FINISHED"}

    def execute(self, context):
        if not self._start(context):
            return {"CANCELLED"}
        try:
            while self._job.step():
                pass
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return self._finish()

    def invoke(self, context, event):
        if not self._start(context):
            return {"CANCELLED"}
        wm = context.window_manager
        wm.progress_begin(0, max(self._job.run.total, 1))
        self._timer = wm.event_timer_add(0.01, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        wm = context.window_manager
        if event.type == "ESC":
            wm.event_timer_remove(self._timer)
            wm.progress_end()
            self.report({"WARNING"}, "refine cancelled; the scene is unchanged")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            more = self._job.step()
        except BimlocError as exc:
            wm.event_timer_remove(self._timer)
            wm.progress_end()
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        wm.progress_update(self._job.run.index)
        context.workspace.status_text_set(f"BIMLoc refine: {self._job.run.index}/{self._job.run.total}")
        if more:
            return {"RUNNING_MODAL"}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        return self._finish()


classes = (BIMLOC_OT_refine_poses,)
