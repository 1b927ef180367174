"""Workflow step state (``scene.bimloc_steps.<step>``): not run / done / stale / failed, with figures.

Operators call ``set_step_state(scene, step, "done", {"figure": value, ...})`` when they finish (or
``"failed"`` with the error message); the sidebar shows it. Finishing a step marks the steps that depend
on it stale when they were done before. Figures are stored as JSON text (numbers and short strings).
"""

from __future__ import annotations

import json
import time

import bpy
from bpy.props import EnumProperty, FloatProperty, PointerProperty, StringProperty

# The workflow steps in sidebar order: (identifier, label, steps whose results this one uses).
STEPS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("model", "Model", ()),
    ("capture", "Capture", ()),
    ("align", "Align", ("model", "capture")),
    ("keyframes", "Keyframes", ("align", "model")),
    ("refine", "Refine", ("keyframes",)),
    ("lidar", "LiDAR", ("model", "align")),
    ("objects", "Objects", ("model",)),
)
STEP_IDS = tuple(s[0] for s in STEPS)
STATES = (
    ("NOT_RUN", "Not run", "The step has not run in this file", "RADIOBUT_OFF", 0),
    ("DONE", "Done", "The step ran and its results are current", "CHECKMARK", 1),
    ("STALE", "Stale", "An input changed since the step ran: run it again", "TIME", 2),
    ("FAILED", "Failed", "The last run failed: see the message", "ERROR", 3),
)
STATE_ICONS = {s[0]: s[3] for s in STATES}


class BIMLOC_PG_step_state(bpy.types.PropertyGroup):
    state: EnumProperty(name="State", items=STATES, default="NOT_RUN")
    figures_json: StringProperty(name="Figures", default="{}", description="Last figures (JSON)")
    message: StringProperty(name="Message", default="")
    finished_at: FloatProperty(name="Finished at", default=0.0, description="Unix time of the last run (s)")


BIMLOC_PG_steps = type("BIMLOC_PG_steps", (bpy.types.PropertyGroup,), {
    "__annotations__": {sid: PointerProperty(type=BIMLOC_PG_step_state, name=label)
                        for sid, label, _deps in STEPS},
    "__doc__": "One state per workflow step",
})


def _step(scene, step: str):
    if step not in STEP_IDS:
        raise KeyError(f"unknown BIMLoc step {step!r}; expected one of {', '.join(STEP_IDS)}")
    return getattr(scene.bimloc_steps, step)


def downstream(step: str) -> list[str]:
    """Steps that use ``step``'s results, directly or through other steps, in sidebar order."""
    out: set[str] = set()
    frontier = {step}
    while frontier:
        nxt = {sid for sid, _label, deps in STEPS if frontier & set(deps)} - out
        out |= nxt
        frontier = nxt
    return [sid for sid in STEP_IDS if sid in out]


def set_step_state(scene, step: str, state: str, figures: dict | None = None, message: str = "") -> None:
    """Record that ``step`` finished with ``state`` ('done', 'failed', 'stale', 'not_run') and figures.

    A step that is done again makes its done dependants stale.
    """
    key = state.upper()
    if key not in STATE_ICONS:
        raise ValueError(f"state {state!r}: expected one of done, failed, stale, not_run")
    item = _step(scene, step)
    item.state = key
    item.message = message
    if figures is not None:
        item.figures_json = json.dumps(figures, default=str)
    if key in ("DONE", "FAILED"):
        item.finished_at = time.time()
    if key == "DONE":
        for dep in downstream(step):
            other = _step(scene, dep)
            if other.state == "DONE":
                other.state = "STALE"


def get_step_state(scene, step: str) -> tuple[str, dict, str]:
    """(state in lower case, figures dict, message) of ``step``."""
    item = _step(scene, step)
    try:
        figures = json.loads(item.figures_json or "{}")
    except json.JSONDecodeError:
        figures = {}
    return item.state.lower(), figures, item.message


def draw_state(layout, scene, step: str) -> None:
    """The step's state line and its last figures (at most six)."""
    item = _step(scene, step)
    state, figures, message = get_step_state(scene, step)
    row = layout.row()
    row.label(text=item.bl_rna.properties["state"].enum_items[item.state].name, icon=STATE_ICONS[item.state])
    if item.finished_at:
        row.label(text=time.strftime("%H:%M:%S", time.localtime(item.finished_at)))
    if message:
        layout.label(text=message[:120], icon="INFO" if state != "failed" else "ERROR")
    if figures:
        box = layout.box().column(align=True)
        for name, value in list(figures.items())[:6]:
            text = f"{value:.4g}" if isinstance(value, float) else str(value)
            box.label(text=f"{name}: {text}")


classes = (BIMLOC_PG_step_state, BIMLOC_PG_steps)


def register_props():
    bpy.types.Scene.bimloc_steps = PointerProperty(type=BIMLOC_PG_steps)


def unregister_props():
    del bpy.types.Scene.bimloc_steps
