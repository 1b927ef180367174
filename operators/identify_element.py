"""Sidebar › 1 Model › Identify Element: which IFC element is under the mouse, at a point or at a face.

Works on both import layouts: an object per product (the object's ``ifc_guid``) and merged storeys (the
face's ``ifc_element`` attribute indexes the object's ``ifc_guids``/``ifc_classes``/``ifc_names``).
The result (GlobalId, class, name, object, face) is reported, stored as JSON in
``scene["bimloc_picked"]`` for the sidebar, and selected: the object becomes active and, on a merged
object, the element's faces are selected (Tab shows them). Headless use (tests, scripts) passes a face
index, a point (``location``, Blender coordinates) or a ray; in the viewport the operator waits for a
click and casts the ray under the mouse.
"""

from __future__ import annotations

import json

import bpy
import numpy as np
from bpy.props import BoolProperty, FloatVectorProperty, IntProperty, StringProperty
from mathutils import Vector

from ..bimloc_addon.errors import BimlocError, InputError
from .import_ifc import ELEMENT_ATTRIBUTE

PICKED_KEY = "bimloc_picked"
NEAR_M = 0.05  # ``location`` picks the closest IFC face within this distance (metres)


def is_ifc_object(obj) -> bool:
    return obj is not None and obj.type == "MESH" and bool(obj.get("ifc_guid"))


def element_at_face(obj, face_index: int) -> dict:
    """{"guid", "ifc_class", "name", "object", "face", "element"} of face ``face_index`` of ``obj``
    (``element``: index into a merged object's lists, -1 for an object per product)."""
    if not is_ifc_object(obj):
        raise InputError(f"{getattr(obj, 'name', obj)!r} is not an object imported from IFC")
    n_faces = len(obj.data.polygons)
    if not 0 <= face_index < n_faces:
        raise InputError(f"{obj.name}: face {face_index} out of range (0..{n_faces - 1})")
    out = {"object": obj.name, "face": int(face_index), "file": obj.get("ifc_file", "")}
    guids = obj.get("ifc_guids")
    if guids is None:
        return {**out, "guid": obj["ifc_guid"], "ifc_class": obj.get("ifc_class", ""),
                "name": obj.get("ifc_name", ""), "element": -1}
    attr = obj.data.attributes.get(ELEMENT_ATTRIBUTE)
    if attr is None:
        raise InputError(f"{obj.name}: merged object without its {ELEMENT_ATTRIBUTE!r} face attribute")
    k = int(attr.data[face_index].value)
    return {**out, "guid": guids[k], "ifc_class": obj["ifc_classes"][k], "name": obj["ifc_names"][k],
            "element": k}


def element_on_ray(context, origin, direction) -> dict:
    """The element whose face the ray (Blender coordinates) hits first."""
    depsgraph = context.evaluated_depsgraph_get()
    hit, _loc, _normal, index, obj, _matrix = context.scene.ray_cast(depsgraph, Vector(origin),
                                                                     Vector(direction).normalized())
    if not hit:
        raise InputError("nothing under the ray")
    obj = obj.original if obj is not None else None
    if not is_ifc_object(obj):
        raise InputError(f"the ray hits {getattr(obj, 'name', '?')!r}, not an object imported from IFC")
    return element_at_face(obj, index)


def _closest_face(mesh, local: np.ndarray):
    """(closest point, face index) on a triangle mesh to a point in its local frame, by open3d (Object.
    closest_point_on_mesh crashes bpy 5.3 on freshly built meshes); None for a mesh without triangles."""
    from ..bimloc_addon.render.raycast import MeshScene

    n = len(mesh.polygons)
    if n == 0 or len(mesh.loops) != 3 * n:
        return None
    co = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    corner = np.empty(3 * n, dtype=np.int32)
    mesh.vertices.foreach_get("co", co)
    mesh.loops.foreach_get("vertex_index", corner)
    points, faces = MeshScene(co.reshape(-1, 3), corner.reshape(-1, 3)).closest_faces(local[None])
    return points[0], int(faces[0])


def element_near(context, location, max_distance: float = NEAR_M) -> dict:
    """The element with the IFC face closest to ``location`` (Blender coordinates), within
    ``max_distance`` metres; only objects whose world box is that near are searched."""
    p = np.asarray(location, dtype=np.float64)
    best = None
    for obj in context.scene.objects:
        if not is_ifc_object(obj):
            continue
        M = np.array(obj.matrix_world, dtype=np.float64)
        box = np.array([tuple(c) for c in obj.bound_box], dtype=np.float64) @ M[:3, :3].T + M[:3, 3]
        if np.any(p < box.min(0) - max_distance) or np.any(p > box.max(0) + max_distance):
            continue
        local = np.array(obj.matrix_world.inverted() @ Vector(p), dtype=np.float64)
        found = _closest_face(obj.data, local)
        if found is None:
            continue
        loc, index = found
        d = float(np.linalg.norm(M[:3, :3] @ loc + M[:3, 3] - p))
        if d <= max_distance and (best is None or d < best[0]):
            best = (d, obj, index)
    if best is None:
        raise InputError(f"no IFC face within {max_distance * 100:.0f} cm of "
                         f"({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f})")
    return {**element_at_face(best[1], best[2]), "distance_m": best[0]}


def select_element(context, picked: dict) -> None:
    """Make the picked object the only selected, active one; on a merged object select the element's
    faces (and their vertices) so Edit Mode shows them."""
    obj = bpy.data.objects[picked["object"]]
    view_layer = context.view_layer
    for o in view_layer.objects:
        if o.select_get():
            o.select_set(False)
    if obj.name in view_layer.objects:
        obj.select_set(True)
        view_layer.objects.active = obj
    if picked["element"] < 0 or obj.mode == "EDIT":
        return
    me = obj.data
    owner = np.empty(len(me.polygons), dtype=np.int32)
    me.attributes[ELEMENT_ATTRIBUTE].data.foreach_get("value", owner)
    faces = owner == picked["element"]
    corner_vert = np.empty(len(me.loops), dtype=np.int32)
    me.loops.foreach_get("vertex_index", corner_vert)
    verts = np.zeros(len(me.vertices), dtype=bool)
    verts[corner_vert.reshape(-1, 3)[faces].ravel()] = True  # merged meshes are triangles
    # Edges are left alone: writing edge selection crashes bpy 5.0.1 (``edges.foreach_set("select")``
    # and ``edge.select = True`` alike); Edit Mode in face select mode shows the faces.
    me.polygons.foreach_set("select", faces)
    me.vertices.foreach_set("select", verts)
    me.update()


class BIMLOC_OT_identify_element(bpy.types.Operator):
    """Report (and select) the IFC element under the mouse: click on the model; Esc or right-click
    cancels. Merged storeys report the element of the face that was clicked"""

    bl_idname = "bimloc.identify_element"
    bl_label = "Identify Element"
    bl_options = {"REGISTER", "UNDO"}

    object_name: StringProperty(name="Object", default="",
                                description="Object for face_index (empty: the active object)")
    face_index: IntProperty(name="Face", default=-1, min=-1, description="Face of the object (-1: not used)")
    use_location: BoolProperty(name="At location", default=False,
                               description="Pick the IFC face closest to Location")
    location: FloatVectorProperty(name="Location", size=3, subtype="TRANSLATION",
                                  description="Point in Blender coordinates (metres)")
    use_ray: BoolProperty(name="Along ray", default=False, description="Pick the first face along the ray")
    ray_origin: FloatVectorProperty(name="Ray origin", size=3, subtype="TRANSLATION")
    ray_direction: FloatVectorProperty(name="Ray direction", size=3, default=(0.0, 0.0, -1.0))
    select: BoolProperty(name="Select", default=True, description="Select the element")

    def _pick(self, context) -> dict:
        if self.face_index >= 0:
            name = self.object_name
            obj = bpy.data.objects.get(name) if name else context.view_layer.objects.active
            if obj is None:
                raise InputError(f"no object named {name!r}" if name else "no active object")
            return element_at_face(obj, self.face_index)
        if self.use_ray:
            return element_on_ray(context, self.ray_origin, self.ray_direction)
        location = self.location if self.use_location else context.scene.cursor.location
        return element_near(context, location)

    def _done(self, context, picked: dict) -> set:
        context.scene[PICKED_KEY] = json.dumps(picked)
        if self.select:
            select_element(context, picked)
        self.report({"INFO"}, f"{picked['guid']} {picked['ifc_class']} {picked['name']!r} "
                              f"({picked['object']}, face {picked['face']})")
        return {"FINISHED"}

    def execute(self, context):
        try:
            picked = self._pick(context)
        except BimlocError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return self._done(context, picked)

    def invoke(self, context, event):
        if self.face_index >= 0 or self.use_location or self.use_ray or context.area is None \
                or context.area.type != "VIEW_3D":
            return self.execute(context)
        context.window.cursor_modal_set("EYEDROPPER")
        context.workspace.status_text_set("Identify Element: click on the model (Esc: cancel)")
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type in {"ESC", "RIGHTMOUSE"}:
            return self._end(context, {"CANCELLED"})
        if event.type != "LEFTMOUSE" or event.value != "PRESS":
            return {"RUNNING_MODAL"} if event.type != "MOUSEMOVE" else {"PASS_THROUGH"}
        ray = _ray_under_mouse(context, event)
        if ray is None:
            return {"RUNNING_MODAL"}  # a click outside a 3D viewport
        try:
            picked = element_on_ray(context, *ray)
        except BimlocError as exc:
            self.report({"WARNING"}, str(exc))
            return self._end(context, {"CANCELLED"})
        return self._end(context, self._done(context, picked))

    def _end(self, context, result):
        context.window.cursor_modal_restore()
        context.workspace.status_text_set(None)
        return result


def _ray_under_mouse(context, event):
    """(origin, direction) in Blender coordinates of the view ray under the mouse, from the 3D viewport
    region the mouse is over; None when it is over none."""
    from bpy_extras import view3d_utils

    for area in context.window.screen.areas:
        if area.type != "VIEW_3D":
            continue
        for region in area.regions:
            if region.type != "WINDOW":
                continue
            x, y = event.mouse_x - region.x, event.mouse_y - region.y
            if 0 <= x < region.width and 0 <= y < region.height:
                rv3d = area.spaces.active.region_3d
                origin = view3d_utils.region_2d_to_origin_3d(region, rv3d, (x, y))
                return origin, view3d_utils.region_2d_to_vector_3d(region, rv3d, (x, y))
    return None


def picked_element(scene) -> dict | None:
    """The last identified element (see the module docstring), None when there is none."""
    text = scene.get(PICKED_KEY)
    return json.loads(text) if text else None


classes = (BIMLOC_OT_identify_element,)
