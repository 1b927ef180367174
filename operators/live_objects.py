"""Live object placement: frames stream in (video, image folder, camera device, or detection files) and
the tracks' objects move in the open scene while the UI stays responsive.

The work is :class:`LiveObjects.step` (one frame: detect or read boxes, place, track, move and keyframe
the objects). ``bimloc.live_objects`` starts a session and, with a window, a timer whose ticks call the
step (one frame per tick) until the input ends or the user presses Esc; ``bimloc.live_objects_step``
advances one frame by hand. The bpy module has no event loop, so tests start a session and step it.
"""

from __future__ import annotations

import bpy

from ..bimloc_addon.errors import BimlocError
from ..bimloc_addon.mapping.session import NOT_READY
from ..panels.state import set_step_state
from .objects import TrackObjects, build_session, settings_of, write_log

_SESSIONS: dict[str, LiveObjects] = {}  # scene name -> running session


class LiveObjects:
    """A LiveSession plus the Blender objects of its tracks, for one scene."""

    def __init__(self, scene, background: bool = False):
        """``background``: frames are read and detected on a reader thread; ``step`` never waits."""
        self.scene_name = scene.name
        self.background = background
        self.setup, self.session = build_session(scene, background)
        s = settings_of(scene)
        self.tracks = TrackObjects(scene, self.setup.placer.mapper.footprints, s.asset)
        self.tracks.link()
        self.max_frames = s.max_frames
        self.finished = False

    def step(self) -> bool:
        """Process the next frame (if the reader has one ready); False when the input has ended (or max
        frames reached)."""
        if self.finished:
            return False
        scene = bpy.data.scenes[self.scene_name]
        result = self.session.step(block=not self.background)
        if result is NOT_READY:
            return True
        if result is None or (self.max_frames and self.session.log.n_frames >= self.max_frames):
            if result is not None:
                self.tracks.apply(result, self.session.first_frame)
            self.finish(scene)
            return False
        self.tracks.apply(result, self.session.first_frame)
        scene.frame_set(scene.frame_start + result.frame - self.session.first_frame)
        return True

    def finish(self, scene) -> None:
        self.finished = True
        self.session.stop()
        log = self.session.log
        write_log(settings_of(scene), log, self.setup.report)
        set_step_state(
            scene,
            "objects",
            "done",
            {
                "frames": log.n_frames,
                "tracks": len(log.tracks()),
                "skipped boxes": len(log.skipped),
                "mode": "live",
            },
        )
        _SESSIONS.pop(self.scene_name, None)


def live_session(scene) -> LiveObjects | None:
    return _SESSIONS.get(scene.name)


class BIMLOC_OT_live_objects(bpy.types.Operator):
    """Place objects live while frames stream in (Esc stops)"""

    bl_idname = "bimloc.live_objects"
    bl_label = "Live Objects"

    _timer = None

    def execute(self, context):
        scene = context.scene
        interactive = context.window is not None and not bpy.app.background  # no event loop in bpy / -b
        old = live_session(scene)
        if old is not None:
            old.finish(scene)
        try:
            live = LiveObjects(scene, background=interactive)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        _SESSIONS[scene.name] = live
        wm = context.window_manager
        if not interactive:  # step by hand
            self.report({"INFO"}, "live session started: step it with bimloc.live_objects_step")
            return {"FINISHED"}
        self._timer = wm.event_timer_add(settings_of(scene).timer_interval, window=context.window)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        live = live_session(context.scene)
        if event.type == "ESC" or live is None:
            if live is not None:
                live.finish(context.scene)
            return self._stop(context, {"CANCELLED"})
        if event.type == "TIMER":
            try:
                going = live.step()
            except BimlocError as exc:
                self.report({"ERROR"}, str(exc))
                live.finish(context.scene)
                return self._stop(context, {"CANCELLED"})
            if not going:
                self.report({"INFO"}, f"live: {live.session.log.n_frames} frames placed")
                return self._stop(context, {"FINISHED"})
        return {"PASS_THROUGH"}

    def _stop(self, context, result):
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        return result


class BIMLOC_OT_live_objects_step(bpy.types.Operator):
    """Process the next frame of the running live session"""

    bl_idname = "bimloc.live_objects_step"
    bl_label = "Live Objects: Next Frame"

    def execute(self, context):
        live = live_session(context.scene)
        if live is None:
            self.report({"ERROR"}, "no live session in this scene: start one with Live Objects")
            return {"CANCELLED"}
        try:
            live.step()
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}


classes = (BIMLOC_OT_live_objects, BIMLOC_OT_live_objects_step)
