"""Operator ``bimloc.localize_lidar``: track LiDAR scans in the BIM map and show the result over the BIM.

Builds (in a "BIMLoc LiDAR" collection): the trajectory as a path, a sensor empty keyframed at each
localized scan, the current scan as points that follow the scene frame (a frame-change handler swaps in
the mesh of the scan localized at that frame; scan k is on frame ``frame_start + k``), and the deviating
points coloured per deviating element (red shades) or not-in-BIM cluster (orange).
"""

import bpy
import numpy as np
from bpy.app.handlers import persistent
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..bimloc_addon.errors import BimlocError
from ..panels.state import set_step_state
from . import convert

COLLECTION = "BIMLoc LiDAR"
SCAN_OBJECT = "LiDAR scan"
SCAN_MESHES_KEY = "bimloc_scan_meshes"  # on the scan object: {str(frame): mesh name}
ELEMENT_COLORS = np.array([[0.9, 0.1, 0.1], [0.75, 0.0, 0.35], [0.95, 0.3, 0.3]])
CLUTTER_COLOR = np.array([1.0, 0.55, 0.0])
SCAN_COLOR = np.array([0.1, 0.8, 0.3])


def show_scan_for_frame(scene) -> None:
    """Give every BIMLoc scan object the mesh of the scan localized at the scene's current frame."""
    for obj in scene.objects:
        frames = obj.get(SCAN_MESHES_KEY)
        if not frames:
            continue
        keys = sorted(int(k) for k in frames.keys())
        f = scene.frame_current
        i = int(np.searchsorted(keys, f, side="right")) - 1
        name = frames[str(keys[max(i, 0)])]
        mesh = bpy.data.meshes.get(name)
        if mesh is not None and obj.data is not mesh:
            obj.data = mesh


@persistent
def _on_frame_change(scene, depsgraph=None):
    show_scan_for_frame(scene)


def deviation_colors(labels: np.ndarray, n_elements: int) -> np.ndarray:
    rgb = np.tile(CLUTTER_COLOR, (len(labels), 1))
    el = (labels >= 0) & (labels < n_elements)
    rgb[el] = ELEMENT_COLORS[labels[el] % len(ELEMENT_COLORS)]
    rgb[labels < 0] = (0.6, 0.6, 0.6)
    return rgb


def build_result(context, result, frame_start: int):
    """Datablocks for a LocalizationResult; linked into the scene only at the end."""
    scene = context.scene
    coll = bpy.data.collections.new(COLLECTION)
    objects = []
    traj = result.trajectory
    if len(traj) >= 2:
        objects.append(convert.new_path_curve("LiDAR trajectory", traj.positions, scene))
    sensor = bpy.data.objects.new("LiDAR sensor", None)
    sensor.empty_display_type = "ARROWS"
    sensor.empty_display_size = 0.5
    index_of = {r.timestamp: r.index for r in result.reports}
    frames = [frame_start + index_of[t] for t in traj.timestamps]
    convert.animate_camera(sensor, frames, traj.poses, scene, camera=False)
    objects.append(sensor)
    scan_meshes = {}
    for k, pts in sorted(result.preview.items()):
        obj = convert.new_points_object(f"LiDAR scan {k:05d}", pts, np.tile(SCAN_COLOR, (len(pts), 1)), scene,
                                        radius_m=0.02)
        mesh = obj.data
        mesh.use_fake_user = True  # kept while other scans are shown
        scan_meshes[str(frame_start + k)] = mesh.name
        bpy.data.objects.remove(obj)
    if scan_meshes:
        first = bpy.data.meshes[next(iter(scan_meshes.values()))]
        holder = convert.new_points_object(SCAN_OBJECT, np.zeros((1, 3)), None, scene, radius_m=0.02)
        old = holder.data
        holder.data = first
        bpy.data.meshes.remove(old)
        holder[SCAN_MESHES_KEY] = scan_meshes
        objects.append(holder)
    dev = result.deviations
    if dev is not None and len(dev["points"]):
        colors = deviation_colors(dev["labels"], len(dev["elements"]))
        obj = convert.new_points_object("LiDAR deviations", dev["points"], colors, scene, radius_m=0.03)
        obj["bimloc_deviating_elements"] = [e.get("guid") or str(e["element"]) for e in dev["elements"]]
        obj["bimloc_not_in_bim_clusters"] = len(dev["not_in_bim"])
        objects.append(obj)
    for obj in objects:
        coll.objects.link(obj)
    scene.collection.children.link(coll)
    scene.frame_start = frame_start
    scene.frame_end = max(scene.frame_end, frame_start + max(len(result.reports) - 1, 0))
    show_scan_for_frame(scene)
    return coll


class BIMLOC_OT_localize_lidar(bpy.types.Operator):
    """Localize LiDAR scans in the BIM map (point-to-plane ICP) and show trajectory, scans and deviations"""

    bl_idname = "bimloc.localize_lidar"
    bl_label = "Localize LiDAR Scans"
    bl_options = {"REGISTER", "UNDO"}

    map_path: StringProperty(name="Map (MAP.ply)", subtype="FILE_PATH")
    model_path: StringProperty(name="Model (IFC)", subtype="FILE_PATH")
    scans_path: StringProperty(name="Scans folder or index", subtype="FILE_PATH")
    bag_path: StringProperty(name="ROS bag", subtype="FILE_PATH")
    topic: StringProperty(name="Topic")
    init_path: StringProperty(name="Initial pose (TUM)", subtype="FILE_PATH")
    global_init: BoolProperty(name="Global initialisation", default=False)
    trajectory_out: StringProperty(name="Write trajectory (TUM)", subtype="FILE_PATH")
    bcf_out: StringProperty(name="Write BCF (.bcfzip)", subtype="FILE_PATH")
    preview_points: IntProperty(name="Points shown per scan", default=4000, min=100)
    frame_start: IntProperty(name="First frame", default=1)

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self, width=420)

    def execute(self, context):
        from ..bimloc_addon.formats.trajectory import write_tum
        from ..bimloc_addon.lidar.pipeline import load_map, localize, open_sequence

        ab = bpy.path.abspath
        try:
            bim_map = load_map(ab(self.map_path) if self.map_path else None,
                               ab(self.model_path) if self.model_path else None)
            scans, total = open_sequence(ab(self.scans_path) if self.scans_path else None,
                                         ab(self.bag_path) if self.bag_path else None, self.topic or None)
            result = localize(bim_map, scans, init_path=ab(self.init_path) if self.init_path else None,
                              global_init=self.global_init, preview_points=self.preview_points, total=total)
            from ..bimloc_addon.fileio import output_transaction

            with output_transaction():  # the trajectory and the BCF file: both replaced or neither
                if self.trajectory_out:
                    write_tum(ab(self.trajectory_out), result.trajectory)
                if self.bcf_out:
                    from ..bimloc_addon.lidar.bcf import write_bcf

                    write_bcf(ab(self.bcf_out), result.deviations, bim_map, result.trajectory)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            set_step_state(context.scene, "lidar", "failed", message=str(exc))
            return {"CANCELLED"}
        build_result(context, result, self.frame_start)
        s = result.summary()
        dev = result.deviations or {}
        set_step_state(context.scene, "lidar", "done",
                       {"scans localized": f"{s['n_localized']}/{s['n_scans']}", "lost": s["n_lost"],
                        "degraded": s["n_degraded"], "recovered": s["n_recovered"],
                        "median ms per scan": round(s["median_time_ms"], 1),
                        "deviating elements": len(dev.get("elements", [])),
                        "not-in-BIM clusters": len(dev.get("not_in_bim", []))})
        self.report({"INFO"}, f"{s['n_localized']}/{s['n_scans']} scans localized ({s['n_lost']} lost, "
                              f"{s['n_degraded']} degraded, {s['n_recovered']} recovered); "
                              f"{len(dev.get('elements', []))} deviating "
                              f"elements, {len(dev.get('not_in_bim', []))} not-in-BIM clusters")
        return {"FINISHED"}


classes = (BIMLOC_OT_localize_lidar,)


def register_props():
    if _on_frame_change not in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.append(_on_frame_change)


def unregister_props():
    if _on_frame_change in bpy.app.handlers.frame_change_post:
        bpy.app.handlers.frame_change_post.remove(_on_frame_change)
