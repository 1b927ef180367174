"""Render BIM keyframes at camera poses (``bimloc.render_keyframes``): the engine's fast raycast views
(image, depth, normals, element ids, edges) or Workbench/Cycles renders, batched in this process."""

from __future__ import annotations

from pathlib import Path

import bpy
from bpy.props import EnumProperty, IntProperty, StringProperty

from ..bimloc_addon.bim.model import load_model
from ..bimloc_addon.errors import BimlocError
from ..bimloc_addon.fileio import output_transaction, write_json
from ..bimloc_addon.formats.intrinsics import read_intrinsics
from ..bimloc_addon.formats.trajectory import read_tum
from ..bimloc_addon.render.keyframes import render_keyframes
from ..panels.state import set_step_state
from .blender_render import render_views


class BIMLOC_OT_render_keyframes(bpy.types.Operator):
    """Render the BIM at every pose of a trajectory with the camera's intrinsics"""

    bl_idname = "bimloc.render_keyframes"
    bl_label = "Render BIM Keyframes"

    model_path: StringProperty(name="IFC model", subtype="FILE_PATH")
    poses_path: StringProperty(name="Poses (TUM)", subtype="FILE_PATH")
    intrinsics_path: StringProperty(name="Intrinsics", subtype="FILE_PATH")
    out_dir: StringProperty(name="Output folder", subtype="DIR_PATH", default="//bimloc_keyframes")
    engine: EnumProperty(name="Engine", items=[("fast", "Fast (raycast)", "depth, normals, ids, edges"),
                                                ("workbench", "Workbench", "Blender Workbench"),
                                                ("cycles", "Cycles", "Blender Cycles on CPU")])
    samples: IntProperty(name="Cycles samples", default=4, min=1)

    def execute(self, context):
        path = self.intrinsics_path or context.scene.bimloc.intrinsics_path
        wm = context.window_manager
        try:
            intr = read_intrinsics(bpy.path.abspath(path))
            traj = read_tum(bpy.path.abspath(self.poses_path))
            model = load_model(bpy.path.abspath(self.model_path))
            out = self.out_dir
            if out.startswith("//") and not bpy.data.filepath:  # unsaved file: beside the poses
                out = str(Path(bpy.path.abspath(self.poses_path)).parent / out[2:])
            out = bpy.path.abspath(out)
            wm.progress_begin(0, len(traj))
            with output_transaction():  # the images and keyframes.json: all replaced or none
                records = render_keyframes(model, intr, traj.timestamps, traj.poses, out, self.engine,
                                           self.samples, progress=lambda done, *_: wm.progress_update(done),
                                           render_views=render_views)
                write_json(f"{out}/keyframes.json", {"engine": self.engine, "frames": records})
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            set_step_state(context.scene, "keyframes", "failed", message=str(exc))
            return {"CANCELLED"}
        finally:
            wm.progress_end()
        set_step_state(context.scene, "keyframes", "done", {"keyframes": len(records), "engine": self.engine},
                       f"rendered into {out}")
        self.report({"INFO"}, f"{len(records)} keyframes ({self.engine}) -> {out}")
        return {"FINISHED"}


classes = (BIMLOC_OT_render_keyframes,)
