"""View3D › Sidebar › BIMLoc: a header panel, then one panel per workflow step in order.

Each step panel shows its state (panels/state.py), its inputs and its buttons. Add a button to a step with
one line in its ``draw_step``: ``op_button(col, "bimloc.<name>", icon=...)`` draws it when the operator is
registered and "not available" otherwise, so the panel never breaks on a missing operator.
"""

import bpy

from . import state


def op_available(idname: str) -> bool:
    """Is the operator ``"bimloc.name"`` registered? (``hasattr(bpy.ops.bimloc, name)`` is always True.)"""
    module, _, name = idname.partition(".")
    return hasattr(bpy.types, f"{module.upper()}_OT_{name}")


def op_button(layout, idname: str, text: str | None = None, icon: str = "NONE"):
    """The operator's button (its properties for setting) or a greyed "not available" label."""
    if op_available(idname):
        return layout.operator(idname, text=text, icon=icon) if text is not None else \
            layout.operator(idname, icon=icon)
    row = layout.row()
    row.enabled = False
    row.label(text=f"{text or idname}: not available", icon="BLANK1")
    return None


def draw_alignment_readout(col, scene):
    """The last alignment (scale, RMSE, residual per pair) and trajectory evaluation (ATE/RPE)."""
    import json

    if scene.get("bimloc_alignment"):
        a = json.loads(scene["bimloc_alignment"])
        box = col.box().column(align=True)
        box.label(text=f"{a['method']}: rmse {a['rmse_m'] * 100:.2f} cm, scale {a['scale']:.4f}",
                  icon="SNAP_ON")
        if a.get("fitness") is not None:
            box.label(text=f"fitness {a['fitness']:.3f}")
        for k, r in enumerate(a.get("residuals_m") or []):
            box.label(text=f"pair {k + 1}: {r * 100:.1f} cm",
                      icon="ERROR" if r > 3 * a["rmse_m"] else "BLANK1")
        for w in a.get("warnings") or []:
            for i in range(0, min(len(w), 240), 60):
                box.label(text=w[i:i + 60], icon="ERROR" if i == 0 else "BLANK1")
        draw_hypotheses(box, a)
    if scene.get("bimloc_evaluation"):
        e = json.loads(scene["bimloc_evaluation"])
        box = col.box().column(align=True)
        box.label(text=f"{e['pairs']} poses, align {e['align']['mode']}", icon="GRAPH")
        for key, unit in (("ate_trans_m", "m"), ("ate_rot_deg", "°"), ("rpe_trans_m", "m"),
                          ("rpe_rot_deg", "°")):
            s = e[key]
            box.label(text=f"{key[:3].upper()} {unit}: rmse {s['rmse']:.4f} mean {s['mean']:.4f} "
                           f"max {s['max']:.4f}")


def draw_hypotheses(box, a: dict):
    """Confidence of a global alignment and its rival alignments, each with a button to use it."""
    if a.get("confidence") is None:
        return
    if a.get("ambiguous"):
        box.alert = True
        why = f"AMBIGUOUS: {a.get('ambiguity', '')}"
        for i in range(0, min(len(why), 240), 60):
            box.label(text=why[i:i + 60], icon="ERROR" if i == 0 else "BLANK1")
        box.label(text="choose an alignment below, or add one pair and Align by Pairs")
    else:
        box.label(text=f"confidence {a['confidence']:.3f} (margin over the next alignment)", icon="CHECKMARK")
    chosen = a.get("chosen", 0)
    for k, h in enumerate(a.get("hypotheses") or []):
        row = box.row(align=True)
        row.label(text=f"#{k + 1}: score {h['score']:.3f}, fit {h['fitness']:.2f}, "
                       f"{h['heading_deg']:.0f}°", icon="RADIOBUT_ON" if k == chosen else "RADIOBUT_OFF")
        if op_available("bimloc.align_hypothesis"):
            row.operator("bimloc.align_hypothesis", text="Use").index = k


def draw_picked_element(col, scene):
    """The element the last Identify Element found: GlobalId, class, name (and its merged object)."""
    import json

    text = scene.get("bimloc_picked")
    if not text:
        return
    p = json.loads(text)
    box = col.box().column(align=True)
    box.label(text=f"{p['ifc_class']}: {p['name'] or '(no name)'}", icon="OBJECT_DATA")
    box.label(text=p["guid"], icon="BLANK1")
    if p.get("element", -1) >= 0:
        box.label(text=f"in {p['object']}, face {p['face']}", icon="BLANK1")


class BIMLOC_PT_main(bpy.types.Panel):
    bl_label = "BIMLoc"
    bl_idname = "BIMLOC_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "BIMLoc"

    def draw(self, context):
        from ..bimloc_addon import deps

        layout = self.layout
        if deps.check_dependencies.cache_info().currsize == 0:
            layout.label(text="Checking dependencies…", icon="TIME")
        else:
            for message in deps.problems():
                box = layout.box()
                box.alert = True
                for i in range(0, min(len(message), 300), 60):
                    box.label(text=message[i:i + 60], icon="ERROR" if i == 0 else "BLANK1")
        settings = context.scene.bimloc
        col = layout.column(align=True)
        col.prop(settings, "project_path")
        row = col.row(align=True)
        op_button(row, "bimloc.run_project", text="Run Project", icon="PLAY")
        op_button(row, "bimloc.write_report", text="Report", icon="TEXT")
        _draw_scheduler(col, context)


def _draw_scheduler(layout, context) -> None:
    """Where Run Project sends the project when the preferences name a Dask scheduler."""
    from ..bimloc_addon import deps
    from .preferences import preferences

    prefs = preferences(context)
    address = prefs.scheduler_address.strip() if prefs is not None else ""
    if not address:
        return
    if not deps.optional_available("distributed"):
        layout.label(text=f"Dask is not installed: {deps.DASK_HINT}", icon="ERROR")
        return
    chunk = f", refine {prefs.refine_chunk} keyframes per task" if prefs.refine_chunk else ""
    layout.label(text=f"Runs on {address}{chunk}", icon="NETWORK_DRIVE")


class _StepPanel:
    """A workflow step's panel: state first, then ``draw_step`` (inputs and buttons)."""

    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "BIMLoc"
    bl_parent_id = "BIMLOC_PT_main"
    step = ""

    def draw(self, context):
        layout = self.layout
        state.draw_state(layout, context.scene, self.step)
        self.draw_step(layout.column(), context, context.scene.bimloc)

    def draw_step(self, col, context, settings):
        raise NotImplementedError


class BIMLOC_PT_model(_StepPanel, bpy.types.Panel):
    bl_label = "1 Model"
    bl_idname = "BIMLOC_PT_model"
    step = "model"

    def draw_step(self, col, context, settings):
        op_button(col, "bimloc.import_ifc", text="Import IFC", icon="IMPORT")
        op_button(col, "bimloc.identify_element", text="Identify Element", icon="EYEDROPPER")
        draw_picked_element(col, context.scene)
        op_button(col, "bimloc.bim_map", text="Build Localization Map", icon="OUTLINER_OB_POINTCLOUD")


class BIMLOC_PT_capture(_StepPanel, bpy.types.Panel):
    bl_label = "2 Capture"
    bl_idname = "BIMLOC_PT_capture"
    step = "capture"

    def draw_step(self, col, context, settings):
        col.prop(settings, "intrinsics_path")
        col.operator("bimloc.add_camera", icon="CAMERA_DATA")
        op_button(col, "bimloc.import_trajectory", text="Import Trajectory", icon="CURVE_PATH")
        op_button(col, "bimloc.import_cloud", text="Import Point Cloud", icon="OUTLINER_OB_POINTCLOUD")
        op_button(col, "bimloc.import_keyframes", text="Keyframes from Video / Images", icon="FILE_MOVIE")


class BIMLOC_PT_align(_StepPanel, bpy.types.Panel):
    bl_label = "3 Align"
    bl_idname = "BIMLOC_PT_align"
    step = "align"

    def draw_step(self, col, context, settings):
        op_button(col, "bimloc.align_global", text="Align without Picks", icon="VIEWZOOM")
        op_button(col, "bimloc.add_pick", text="Add Point Pair Pick", icon="EMPTY_SINGLE_ARROW")
        row = col.row(align=True)
        op_button(row, "bimloc.align_pairs", text="Align by Pairs", icon="SNAP_ON")
        op_button(row, "bimloc.align_icp", text="Refine by ICP", icon="SNAP_FACE")
        op_button(col, "bimloc.evaluate_trajectory", text="Evaluate Trajectory", icon="GRAPH")
        draw_alignment_readout(col, context.scene)


class BIMLOC_PT_keyframes(_StepPanel, bpy.types.Panel):
    bl_label = "4 Keyframes"
    bl_idname = "BIMLOC_PT_keyframes"
    step = "keyframes"

    def draw_step(self, col, context, settings):
        op_button(col, "bimloc.render_keyframes", text="Render Keyframes", icon="RENDER_STILL")


class BIMLOC_PT_refine(_StepPanel, bpy.types.Panel):
    bl_label = "5 Refine"
    bl_idname = "BIMLOC_PT_refine"
    step = "refine"

    def draw_step(self, col, context, settings):
        op_button(col, "bimloc.refine_poses", text="Refine Poses", icon="ORIENTATION_GIMBAL")
        box = col.box().column(align=True)
        box.label(text="Look through", icon="HIDE_OFF")
        box.prop(settings, "background_alpha", slider=True)
        row = box.row(align=True)
        op = op_button(row, "bimloc.look_through", text="Prev", icon="TRIA_LEFT")
        if op is not None:
            op.offset = -1
        op = op_button(row, "bimloc.look_through", text="Look", icon="HIDE_OFF")
        if op is not None:
            op.offset = 0
        op = op_button(row, "bimloc.look_through", text="Next", icon="TRIA_RIGHT")
        if op is not None:
            op.offset = 1
        row = box.row(align=True)
        op = op_button(row, "bimloc.look_through", text="Next Flagged", icon="ERROR")
        if op is not None:
            op.offset, op.flagged_only = 1, True
        op_button(row, "bimloc.color_cameras_by_error", text="Colour by Error", icon="COLOR")
        box.prop(settings, "show_vp_overlay")


class BIMLOC_PT_lidar(_StepPanel, bpy.types.Panel):
    bl_label = "6 LiDAR"
    bl_idname = "BIMLOC_PT_lidar"
    step = "lidar"

    def draw_step(self, col, context, settings):
        op_button(col, "bimloc.localize_lidar", text="Localize LiDAR Scans", icon="OUTLINER_OB_POINTCLOUD")


class BIMLOC_PT_objects(_StepPanel, bpy.types.Panel):
    bl_label = "7 Objects"
    bl_idname = "BIMLOC_PT_objects"
    step = "objects"

    def draw_step(self, col, context, settings):
        objects = getattr(context.scene, "bimloc_objects", None)
        if objects is not None:
            for name in ("camera_path", "frames_path", "detections", "ifc_path", "floor_z",
                         "calibration_path", "classes_path", "asset", "smoothing", "output_path"):
                col.prop(objects, name)
        op_button(col, "bimloc.setup_fixed_camera", text="Set Up Fixed Camera", icon="CAMERA_DATA")
        op_button(col, "bimloc.map_objects", text="Map Detected Objects", icon="OBJECT_DATA")
        op_button(col, "bimloc.live_objects", text="Live Objects", icon="PLAY")


classes = (BIMLOC_PT_main, BIMLOC_PT_model, BIMLOC_PT_capture, BIMLOC_PT_align, BIMLOC_PT_keyframes,
           BIMLOC_PT_refine, BIMLOC_PT_lidar, BIMLOC_PT_objects)
STEP_PANELS = {cls.step: cls for cls in classes[1:]}
assert tuple(STEP_PANELS) == state.STEP_IDS, "one step panel per workflow step, in order"


def _check_dependencies_soon():
    from ..bimloc_addon import deps

    deps.check_dependencies()  # imports cv2/open3d/ifcopenshell once, after Blender has started


def register_props():
    if not bpy.app.timers.is_registered(_check_dependencies_soon):
        bpy.app.timers.register(_check_dependencies_soon, first_interval=0.5)


def unregister_props():
    if bpy.app.timers.is_registered(_check_dependencies_soon):
        bpy.app.timers.unregister(_check_dependencies_soon)
