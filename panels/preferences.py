"""Add-on preferences: the defaults the sidebar and operators start from (Edit › Preferences › BIMLoc)."""

from __future__ import annotations

import bpy
from bpy.props import FloatProperty, IntProperty, StringProperty

# The add-on's module name ('bl_ext.<repo>.bimloc'): preferences are keyed by it.
ADDON_ID = __package__.rpartition(".")[0]


class BIMLOC_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_ID

    default_intrinsics_path: StringProperty(
        name="Default intrinsics", subtype="FILE_PATH",
        description="Intrinsics file used when a scene names none (BIMLoc JSON, OpenCV or ROS YAML)")
    keyframe_every: IntProperty(name="Keyframe every N frames", min=1, default=10,
                                description="Default spacing of keyframes along a capture")
    photo_opacity: FloatProperty(name="Photo opacity", min=0.0, max=1.0, default=0.6,
                                 description="Default opacity of the photo over the BIM in Look Through")
    error_good_m: FloatProperty(name="Good position error (m)", min=0.0, default=0.05, unit="LENGTH",
                                description="Cameras at or below this error are drawn green")
    error_bad_m: FloatProperty(name="Flag position error (m)", min=0.0, default=0.30, unit="LENGTH",
                               description="Cameras at or above this error are drawn red and flagged")
    error_bad_deg: FloatProperty(name="Flag rotation error (°)", min=0.0, default=5.0,
                                 description="Cameras at or above this rotation error are flagged")
    report_dir: StringProperty(name="Report folder", subtype="DIR_PATH", default="//bimloc_report",
                               description="Where the panel's Write Report puts report.html and its plots")
    scheduler_address: StringProperty(
        name="Dask scheduler", default="",
        description="Run Project sends the project to this Dask scheduler (tcp://host:8786) instead of "
                    "running it in this Blender; needs dask[distributed]")
    refine_chunk: IntProperty(
        name="Refine keyframes per task", min=0, default=0,
        description="On the scheduler, a refine step runs as tasks of this many keyframes each, spread "
                    "over the workers (run --refine-chunk); 0 runs each refine step as one task")

    def draw(self, context):
        draw_preferences(self.layout, self)


def draw_preferences(layout, prefs) -> None:
    """The defaults, then one line per runtime dependency (version, or the problem and its fix)."""
    from ..bimloc_addon import deps

    col = layout.column()
    for name in ("default_intrinsics_path", "keyframe_every", "photo_opacity", "error_good_m",
                 "error_bad_m", "error_bad_deg", "report_dir", "scheduler_address", "refine_chunk"):
        col.prop(prefs, name)
    if prefs.scheduler_address and not deps.optional_available("distributed"):
        col.label(text=f"Dask is not installed: {deps.DASK_HINT}", icon="ERROR")
    box = layout.box().column(align=True)
    box.label(text="Dependencies")
    for status in deps.check_dependencies():
        box.label(text=f"{status.name} {status.version}" if status.ok else status.message[:150],
                  icon="CHECKMARK" if status.ok else "ERROR")


def preferences(context=None):
    """The add-on's preferences, or None when they are not registered under this module name."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_ID)
    return addon.preferences if addon is not None else None


classes = (BIMLOC_AP_preferences,)
