"""Aligning a cloud and its trajectory to the BIM in the viewport: point-pair picks, ICP, evaluation.

Picks are empties (``bimloc_pick_role`` 'source' on the cloud, 'target' on the BIM, ``bimloc_pick_index``
pairing them), placed at the selected vertex of the active mesh or at the 3D cursor. Solving updates
``bimloc_transform`` on the cloud and on the trajectory root it is linked to (``bimloc_trajectory``),
and writes each pick's residual (``bimloc_residual_m``) for the panel.
"""

from __future__ import annotations

import json

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..bimloc_addon import align as engine
from ..bimloc_addon.errors import BimlocError, GeometryError, InputError
from ..bimloc_addon.formats.clouds import read_cloud
from ..bimloc_addon.formats.trajectory import read_trajectory
from ..bimloc_addon.metrics import evaluate
from . import convert
from .import_cloud import get_transform, set_transform

PICKS_COLLECTION = "BIMLoc Picks"


def aligned_objects(context):
    """The active object with a ``bimloc_transform`` and the trajectory root linked to it."""
    obj = context.active_object
    if obj is None or obj.get("bimloc_transform") is None:
        raise InputError("make the cloud (or trajectory root) to align the active object")
    out = [obj]
    linked = bpy.data.objects.get(obj.get("bimloc_trajectory", ""))
    if linked is not None and linked is not obj:
        out.append(linked)
    return out


def picks(scene, role: str) -> dict[int, object]:
    return {int(o["bimloc_pick_index"]): o for o in scene.objects if o.get("bimloc_pick_role") == role}


def pick_location(context):
    """The selected vertex of the active mesh (BIM frame) if exactly one, else the 3D cursor."""
    obj, scene = context.active_object, context.scene
    if obj is not None and obj.type == "MESH" and obj.get("bimloc_pick_role") is None:
        if obj.mode == "EDIT":
            obj.update_from_editmode()
        sel = np.zeros(len(obj.data.vertices), dtype=bool)
        obj.data.vertices.foreach_get("select", sel)
        if sel.sum() == 1:
            return convert.mesh_world_vertices(obj, scene)[np.argmax(sel)]
    return convert.cursor_world_location(scene)


class BIMLOC_OT_add_pick(bpy.types.Operator):
    """Add a point-pair pick at the selected vertex (or the 3D cursor): on the cloud or on the BIM"""

    bl_idname = "bimloc.add_pick"
    bl_label = "Add Pick"
    bl_options = {"REGISTER", "UNDO"}

    role: EnumProperty(items=[("source", "Cloud", "a point on the cloud"),
                              ("target", "BIM", "the same point on the BIM")], name="On")
    location: bpy.props.FloatVectorProperty(name="BIM position (m)", size=3, default=(0.0, 0.0, 0.0))
    use_location: BoolProperty(name="Use the given position", default=False)

    def execute(self, context):
        scene = context.scene
        p = np.array(self.location, dtype=np.float64) if self.use_location else pick_location(context)
        taken = picks(scene, self.role)
        index = 1 + max(taken, default=0)
        obj = bpy.data.objects.new(f"Pick {'S' if self.role == 'source' else 'T'}{index}", None)
        obj.empty_display_type = "SPHERE" if self.role == "source" else "CUBE"
        obj.empty_display_size = 0.05
        convert.set_world_location(obj, scene, p)
        obj["bimloc_pick_role"] = self.role
        obj["bimloc_pick_index"] = index
        convert.ensure_collection(PICKS_COLLECTION, scene.collection).objects.link(obj)
        self.report({"INFO"}, f"{obj.name} at {np.round(p, 3).tolist()}")
        return {"FINISHED"}


def solve_picks(scene, with_scale: bool) -> engine.AlignResult:
    src, dst = picks(scene, "source"), picks(scene, "target")
    common = sorted(set(src) & set(dst))
    if len(common) < 3:
        raise GeometryError(f"point pairs: {len(common)} complete pairs (cloud and BIM pick with the same "
                            "number); need at least 3")
    P = np.array([convert.world_location(src[k], scene) for k in common])
    Q = np.array([convert.world_location(dst[k], scene) for k in common])
    result = engine.solve_pairs(P, Q, with_scale)
    for k, r in zip(common, result.residuals_m, strict=True):
        src[k]["bimloc_residual_m"] = r
        dst[k]["bimloc_residual_m"] = r
    return result


def apply_alignment(context, result: engine.AlignResult, compose: bool = True) -> list:
    """Set the new transform (``result`` after the current one when ``compose``) on the aligned objects."""
    scene = context.scene
    objs = aligned_objects(context)
    for obj in objs:
        T = result.matrix @ get_transform(obj) if compose else result.matrix
        set_transform(obj, T, scene)
        obj["bimloc_align_method"] = result.method
        obj["bimloc_align_rmse_m"] = result.rmse_m
        if result.fitness is not None:
            obj["bimloc_align_fitness"] = result.fitness
    scene["bimloc_alignment"] = json.dumps(result.to_dict())
    return objs


class BIMLOC_OT_align_pairs(bpy.types.Operator):
    """Solve the similarity from the cloud/BIM pick pairs; apply it to the active cloud and its trajectory"""

    bl_idname = "bimloc.align_pairs"
    bl_label = "Align from Pairs"
    bl_options = {"REGISTER", "UNDO"}

    with_scale: BoolProperty(name="Estimate scale", default=False,
                             description="for SLAM clouds of unknown scale (monocular)")
    move_source_picks: BoolProperty(name="Move cloud picks along", default=True)

    def execute(self, context):
        try:
            aligned_objects(context)
            if 0 < n_complete_pairs(context.scene) < 3 and stored_hypotheses(context.scene):
                return self.decide(context)
            result = solve_picks(context.scene, self.with_scale)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for w in result.warnings:
            self.report({"WARNING"}, w)
        apply_alignment(context, result)
        if self.move_source_picks:
            scene = context.scene
            for obj in picks(scene, "source").values():
                p = engine.transform_points(result.matrix, convert.world_location(obj, scene))
                convert.set_world_location(obj, scene, p)
        res = ", ".join(f"{r * 100:.1f}" for r in result.residuals_m)
        if result.warnings:
            context.scene["bimloc_alignment"] = json.dumps(result.to_dict())
        self.report({"INFO"}, f"pairs: rmse {result.rmse_m * 100:.2f} cm, scale {result.scale:.5f}; "
                              f"residuals (cm): {res}")
        return {"FINISHED"}


    def decide(self, context):
        """Fewer than 3 pairs after a global alignment: the pair chooses among its rival alignments."""
        from ..bimloc_addon.align_global import choose_by_pair

        scene = context.scene
        src, dst = picks(scene, "source"), picks(scene, "target")
        k = max(set(src) & set(dst))
        cloud_obj = aligned_objects(context)[0]
        # the cloud pick is in the BIM frame as currently placed: back to the cloud's own frame
        p = engine.transform_points(np.linalg.inv(get_transform(cloud_obj)),
                                    convert.world_location(src[k], scene))
        hyps = stored_hypotheses(scene)
        choice = choose_by_pair(hyps, p, convert.world_location(dst[k], scene))
        apply_hypothesis(context, choice)
        self.report({"INFO"}, f"pair {k} chose alignment #{choice + 1} of {len(hyps)}")
        return {"FINISHED"}


def n_complete_pairs(scene) -> int:
    return len(set(picks(scene, "source")) & set(picks(scene, "target")))


def stored_hypotheses(scene) -> list[dict]:
    """The rival alignments of the last global alignment (scene["bimloc_alignment"]), best first."""
    raw = scene.get("bimloc_alignment")
    return list(json.loads(raw).get("hypotheses") or []) if raw else []


def apply_hypothesis(context, index: int) -> engine.AlignResult:
    """Place the active cloud (and its trajectory) with rival alignment ``index`` (source -> BIM); the
    list stays, with ``chosen`` set, so the user can switch again."""
    scene = context.scene
    data = json.loads(scene["bimloc_alignment"])
    hyps = data.get("hypotheses") or []
    if not 0 <= index < len(hyps):
        raise InputError(f"no alignment #{index + 1}: the last global alignment kept {len(hyps)}")
    h = hyps[index]
    result = engine.AlignResult(np.array(h["matrix"], dtype=np.float64), data["method"], h["rmse_m"],
                                h["fitness"])
    for obj in aligned_objects(context):
        set_transform(obj, result.matrix, scene)
        obj["bimloc_align_method"] = f"{data['method']} #{index + 1}"
        obj["bimloc_align_fitness"] = h["fitness"]
    data["chosen"] = index
    data["matrix"], data["fitness"], data["rmse_m"] = h["matrix"], h["fitness"], h["rmse_m"]
    scene["bimloc_alignment"] = json.dumps(data)
    return result


class BIMLOC_OT_align_hypothesis(bpy.types.Operator):
    """Use one of the rival alignments the global alignment kept (shown in the Align panel)"""

    bl_idname = "bimloc.align_hypothesis"
    bl_label = "Use Alignment"
    bl_options = {"REGISTER", "UNDO"}

    index: IntProperty(name="Alignment", default=0, min=0, description="0 = the best")

    def execute(self, context):
        try:
            if not stored_hypotheses(context.scene):
                raise InputError("no rival alignments: run Align without Picks first")
            apply_hypothesis(context, self.index)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"alignment #{self.index + 1} applied")
        return {"FINISHED"}


def bim_solids(context):
    """(vertices, faces) of the selected BIM objects whose IFC class is a solid of the free-space test."""
    from ..bimloc_addon.align_global import SOLID_CLASSES

    verts, faces, n = [], [], 0
    for obj in context.selected_objects:
        if obj.type != "MESH" or obj.get("ifc_class") not in SOLID_CLASSES:
            continue
        v, f = convert.mesh_world_triangles(obj, context.scene)
        if len(f):
            verts.append(v)
            faces.append(f + n)
            n += len(v)
    return (np.vstack(verts), np.vstack(faces)) if verts else (None, None)


class BIMLOC_OT_align_global(bpy.types.Operator):
    """Align the active cloud (and its trajectory) to the selected BIM objects without picks: a search of
    heading, position and storey for a gravity-aligned cloud; rival alignments are kept in the panel"""

    bl_idname = "bimloc.align_global"
    bl_label = "Align without Picks"
    bl_options = {"REGISTER", "UNDO"}

    map_spacing: FloatProperty(name="Map spacing (m)", default=0.1, min=0.02)
    level: BoolProperty(name="Level from floors/ceilings", default=False,
                        description="for clouds without IMU gravity")
    max_points: IntProperty(name="Cloud points used", default=1_000_000, min=1000)

    def execute(self, context):
        from ..bimloc_addon.align_global import GlobalMap, global_align

        try:
            objs = aligned_objects(context)
            cloud_obj = objs[0]
            path = cloud_obj.get("bimloc_cloud_path")
            if not path:
                raise InputError(f"{cloud_obj.name} is not a BIMLoc cloud (no bimloc_cloud_path)")
            pts, nrm = bim_map(context, self.map_spacing)
            sv, sf = bim_solids(context)
            gm = GlobalMap(pts, nrm, sv, sf)
            source = read_cloud(path).decimated(self.max_points).points
            sensor = None
            root = objs[1] if len(objs) > 1 else None
            if root is not None and root.get("bimloc_trajectory_path"):
                fmt = root.get("bimloc_trajectory_format", "AUTO")
                sensor = read_trajectory(root["bimloc_trajectory_path"],
                                         None if fmt == "AUTO" else fmt).positions
            result = global_align(source, gm, sensor=sensor, level=self.level).result
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        apply_alignment(context, result, compose=False)
        if result.ambiguous:
            self.report({"WARNING"}, f"ambiguous: {result.ambiguity}; choose among the "
                                     f"{len(result.hypotheses)} alignments in the Align panel or add a pair")
        else:
            self.report({"INFO"}, f"aligned: fitness {result.fitness:.3f}, "
                                  f"confidence {result.confidence:.3f}")
        return {"FINISHED"}


def bim_map(context, spacing_m: float):
    """Points and outward normals sampled on the selected BIM meshes (not clouds, not picks)."""
    from ..bimloc_addon.bim.sampling import orient_outward

    verts, faces, owner, n = [], [], [], 0
    for obj in context.selected_objects:
        if obj.type != "MESH" or obj.get("bimloc_cloud_path") or obj is context.active_object:
            continue
        v, f = convert.mesh_world_triangles(obj, context.scene)
        if len(f):
            verts.append(v)
            faces.append(f + n)
            owner.append(np.full(len(f), len(owner), dtype=np.int32))
            n += len(v)
    if not verts:
        raise InputError("select the BIM objects to align to (and make the cloud active)")
    v = np.vstack(verts)
    return engine.sample_mesh(v, orient_outward(v, np.vstack(faces), np.concatenate(owner)), spacing_m)


class BIMLOC_OT_align_icp(bpy.types.Operator):
    """Refine the active cloud's alignment with point-to-plane ICP against the selected BIM objects"""

    bl_idname = "bimloc.align_icp"
    bl_label = "Refine with ICP"
    bl_options = {"REGISTER", "UNDO"}

    voxels: StringProperty(name="Voxels (m)", default=",".join(map(str, engine.DEFAULT_VOXELS_M)),
                           description="coarse-to-fine voxel sizes")
    map_spacing: FloatProperty(name="Map spacing (m)", default=0.05, min=0.005)
    max_points: IntProperty(name="Cloud points used", default=300_000, min=1000)
    use_global: BoolProperty(name="Global registration first", default=False,
                             description="FPFH + RANSAC proposes the start (no picks needed)")

    def execute(self, context):
        try:
            objs = aligned_objects(context)
            cloud_obj = objs[0]
            path = cloud_obj.get("bimloc_cloud_path")
            if not path:
                raise InputError(f"{cloud_obj.name} is not a BIMLoc cloud (no bimloc_cloud_path)")
            voxels = tuple(float(v) for v in self.voxels.split(","))
            target, normals = bim_map(context, self.map_spacing)
            source = read_cloud(path).decimated(self.max_points).points
            init = get_transform(cloud_obj)
            if self.use_global:
                glob = engine.global_registration(engine.transform_points(init, source), target,
                                                  voxel_m=0.15, target_normals=normals)
                init = glob.matrix @ init
            result = engine.icp(source, target, normals, init=init, voxels_m=voxels)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except ValueError:
            self.report({"ERROR"}, f"voxels must be numbers separated by commas, not {self.voxels!r}")
            return {"CANCELLED"}
        result.method = "global+icp" if self.use_global else "icp"
        delta = result.matrix @ np.linalg.inv(get_transform(cloud_obj))
        apply_alignment(context, engine.AlignResult(delta, result.method, result.rmse_m, result.fitness))
        self.report({"INFO"}, f"ICP: fitness {result.fitness:.3f}, inlier rmse {result.rmse_m * 100:.2f} cm")
        return {"FINISHED"}


class BIMLOC_OT_evaluate_trajectory(bpy.types.Operator):
    """ATE/RPE of the active trajectory (as aligned) against a reference file; shown in the panel"""

    bl_idname = "bimloc.evaluate_trajectory"
    bl_label = "Evaluate Trajectory"
    bl_options = {"REGISTER"}

    reference_path: StringProperty(name="Reference", subtype="FILE_PATH")
    align: EnumProperty(name="Align", items=[("none", "None", "as placed"), ("se3", "SE(3)", ""),
                                             ("sim3", "Sim(3)", "")], default="none")
    delta: FloatProperty(name="RPE delta", default=1.0, min=0.001)
    delta_unit: EnumProperty(name="Unit", items=[("frames", "frames", ""), ("m", "m", "")], default="frames")

    def execute(self, context):
        obj = context.active_object
        try:
            if obj is None or not obj.get("bimloc_trajectory_path"):
                raise InputError("make a trajectory root (imported with BIMLoc) the active object")
            fmt = obj.get("bimloc_trajectory_format", "AUTO")
            est = read_trajectory(obj["bimloc_trajectory_path"], None if fmt == "AUTO" else fmt)
            est = est.transformed(world=get_transform(obj))
            ref = read_trajectory(bpy.path.abspath(self.reference_path))
            result = evaluate(ref, est, align=self.align, delta=self.delta, delta_unit=self.delta_unit)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        result.pop("matched_timestamps")
        context.scene["bimloc_evaluation"] = json.dumps(result)
        self.report({"INFO"}, f"ATE rmse {result['ate_trans_m']['rmse']:.4f} m, "
                              f"{result['ate_rot_deg']['rmse']:.3f}°; {result['pairs']} pairs")
        return {"FINISHED"}


classes = (BIMLOC_OT_add_pick, BIMLOC_OT_align_pairs, BIMLOC_OT_align_icp, BIMLOC_OT_align_global,
           BIMLOC_OT_align_hypothesis, BIMLOC_OT_evaluate_trajectory)
