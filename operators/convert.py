"""The Blender boundary: engine data (numpy, Intrinsics, poses) <-> Blender datablocks.

The only place that knows Blender's camera convention (looks along -Z, +Y up):
``T_blender = T_wc @ diag(1, -1, -1, 1)``. World coordinates in Blender are BIM coordinates minus the
scene's false origin (``scene["bimloc_false_origin"]``, metres), so that large site coordinates keep
their precision in Blender's single-precision matrices; the engine keeps float64 BIM coordinates.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from ..bimloc_addon.camera import Intrinsics
from ..bimloc_addon.errors import GeometryError

CV_TO_BLENDER_CAMERA = np.diag([1.0, -1.0, -1.0, 1.0])
SENSOR_WIDTH_MM = 36.0


# --- false origin -----------------------------------------------------------------------------------
def false_origin(scene) -> np.ndarray:
    return np.asarray(scene.get("bimloc_false_origin", (0.0, 0.0, 0.0)), dtype=np.float64)


def set_false_origin(scene, origin) -> None:
    scene["bimloc_false_origin"] = [float(v) for v in origin]


def world_location(obj, scene) -> np.ndarray:
    """An object's position in the BIM frame (float64, metres): its world translation plus the false
    origin."""
    return np.array(obj.matrix_world.translation, dtype=np.float64) + false_origin(scene)


def set_world_location(obj, scene, p) -> None:
    """Place an object at the BIM-frame position ``p`` (metres), i.e. at ``p`` minus the false origin."""
    obj.location = [float(c) for c in np.asarray(p, dtype=np.float64) - false_origin(scene)]


def cursor_world_location(scene) -> np.ndarray:
    """The 3D cursor in the BIM frame."""
    return np.array(scene.cursor.location, dtype=np.float64) + false_origin(scene)


# --- poses ------------------------------------------------------------------------------------------
def blender_matrix_from_pose(T_wc: np.ndarray, scene=None, camera: bool = True) -> Matrix:
    """Object matrix_world for a pose in the BIM frame; ``camera`` flips OpenCV to Blender camera axes."""
    T = np.array(T_wc, dtype=np.float64)
    if camera:
        T = T @ CV_TO_BLENDER_CAMERA
    if scene is not None:
        T[:3, 3] -= false_origin(scene)
    return Matrix(T.tolist())


def pose_from_blender_matrix(M, scene=None, camera: bool = True) -> np.ndarray:
    """Inverse of blender_matrix_from_pose (scale is removed for cameras)."""
    T = np.array(M, dtype=np.float64)
    if scene is not None:
        T[:3, 3] += false_origin(scene)
    if camera:
        R = T[:3, :3] / np.linalg.norm(T[:3, :3], axis=0)
        T[:3, :3] = R
        T = T @ CV_TO_BLENDER_CAMERA
    return T


# --- cameras ----------------------------------------------------------------------------------------
def apply_intrinsics(cam, scene, intr: Intrinsics) -> None:
    """Set Blender camera data and the scene's render size so Blender projects like ``intr``'s pinhole.

    Horizontal sensor fit; fx != fy becomes a pixel aspect; the principal point becomes shift_x/shift_y
    (in units of the image width, as Blender defines them). Distortion is not representable here.
    """
    r = scene.render
    r.resolution_x, r.resolution_y, r.resolution_percentage = intr.width, intr.height, 100
    ycor = intr.fx / intr.fy  # Blender: pixel_aspect_y / pixel_aspect_x
    if ycor >= 1.0:
        r.pixel_aspect_x, r.pixel_aspect_y = 1.0, ycor
    else:
        r.pixel_aspect_x, r.pixel_aspect_y = 1.0 / ycor, 1.0
    cam.type = "PERSP"
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = SENSOR_WIDTH_MM
    cam.lens = intr.fx * SENSOR_WIDTH_MM / intr.width
    # Pixel-centre convention: pixel (0, 0)'s centre is 0.5 px in from the image's top-left corner.
    cam.shift_x = (intr.width / 2.0 - (intr.cx + 0.5)) / intr.width
    cam.shift_y = ((intr.cy + 0.5) - intr.height / 2.0) * ycor / intr.width


def intrinsics_from_camera(cam, scene) -> Intrinsics:
    """The pinhole Intrinsics that a Blender camera and the scene's render settings describe."""
    r = scene.render
    w = r.resolution_x * r.resolution_percentage // 100
    h = r.resolution_y * r.resolution_percentage // 100
    ycor = r.pixel_aspect_y / r.pixel_aspect_x
    if cam.sensor_fit == "AUTO":  # Blender: sensor_width, fitted to the larger aspect-corrected side
        sensor = cam.sensor_width
        horizontal = w * r.pixel_aspect_x >= h * r.pixel_aspect_y
    else:
        horizontal = cam.sensor_fit == "HORIZONTAL"
        sensor = cam.sensor_width if horizontal else cam.sensor_height
    viewfac = w if horizontal else ycor * h
    fx = cam.lens * viewfac / sensor
    fy = fx / ycor
    cx = w / 2.0 - cam.shift_x * viewfac - 0.5
    cy = h / 2.0 + cam.shift_y * viewfac / ycor - 0.5
    return Intrinsics(w, h, fx, fy, cx, cy)


def new_camera_object(name: str, intr: Intrinsics, T_wc: np.ndarray, scene, collection=None):
    """Create (not link unless ``collection`` is given) a camera object at a pose with the intrinsics."""
    cam = bpy.data.cameras.new(name)
    apply_intrinsics(cam, scene, intr)
    obj = bpy.data.objects.new(name, cam)
    obj.matrix_world = blender_matrix_from_pose(T_wc, scene)
    obj["bimloc_intrinsics"] = [intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy]
    if collection is not None:
        collection.objects.link(obj)
    return obj


def intrinsics_of_object(obj, scene) -> Intrinsics:
    """Intrinsics stored on a BIMLoc camera, else derived from the Blender camera data."""
    stored = obj.get("bimloc_intrinsics")
    if stored is not None and len(stored) == 6:
        w, h, fx, fy, cx, cy = stored
        return Intrinsics(int(w), int(h), fx, fy, cx, cy)
    return intrinsics_from_camera(obj.data, scene)


def set_object_matrices(objects, matrices: np.ndarray) -> None:
    """Give the objects of ``objects`` (a collection's ``objects``: unparented, rotation mode XYZ) their
    (4, 4) world matrices (Blender coordinates), in order: one ``foreach_set`` per channel (location,
    Euler, scale, and the evaluated matrix, so that reads before the next depsgraph update agree), ~20x
    faster than ``matrix_world`` object by object. Matrices with shear (not rotation times scale) are set
    object by object, as Blender decomposes them."""
    M = np.asarray(matrices, dtype=np.float64).reshape(-1, 4, 4)
    if len(M) == 0:
        return
    A = M[:, :3, :3]
    scale = np.sqrt((A * A).sum(axis=1))  # column norms
    det = np.einsum("ij,ij->i", A[:, :, 0], np.cross(A[:, :, 1], A[:, :, 2]))
    scale[det < 0] *= -1.0  # a mirror: negative scale (Blender: all three axes)
    R = A / np.where(scale == 0, 1.0, scale)[:, None, :]
    sheared = (scale == 0).any(axis=1)  # column by column: ~10x faster than numpy's batched det/matmul
    for a, b in ((0, 1), (0, 2), (1, 2)):  # columns not orthogonal
        sheared |= np.abs(np.einsum("ij,ij->i", R[:, :, a], R[:, :, b])) > 1e-5
    cy = np.hypot(R[:, 0, 0], R[:, 1, 0])
    gimbal = cy < 16 * np.finfo(np.float32).eps
    # Blender's mat3_to_eul (XYZ): R = Rz @ Ry @ Rx
    x = np.where(gimbal, np.arctan2(-R[:, 1, 2], R[:, 1, 1]), np.arctan2(R[:, 2, 1], R[:, 2, 2]))
    z = np.where(gimbal, 0.0, np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    euler = np.stack([x, np.arctan2(-R[:, 2, 0], cy), z], axis=1)
    objects.foreach_set("location", M[:, :3, 3].astype(np.float32).ravel())
    objects.foreach_set("rotation_euler", euler.astype(np.float32).ravel())
    objects.foreach_set("scale", scale.astype(np.float32).ravel())
    objects.foreach_set("matrix_world", M.astype(np.float32).transpose(0, 2, 1).ravel())  # column-major
    for i in np.flatnonzero(sheared):
        objects[int(i)].matrix_world = Matrix(M[i].tolist())


# --- collections ------------------------------------------------------------------------------------
def ensure_collection(name: str, parent=None):
    """The child collection ``name`` of ``parent`` (scene collection if None), created when missing."""
    parent = parent or bpy.context.scene.collection
    coll = parent.children.get(name)
    if coll is None:
        coll = bpy.data.collections.new(name)
        parent.children.link(coll)
    return coll


# --- meshes -----------------------------------------------------------------------------------------
def mesh_from_arrays(name: str, vertices: np.ndarray, faces: np.ndarray, offset=None, face_data=None,
                     checked: bool = False):
    """A mesh datablock from Nx3 float64 vertices (minus ``offset``) and Mx3 int triangles, built with
    ``foreach_set`` from one buffer per attribute.

    ``face_data``: per-triangle integer arrays, set before validation so they stay with their faces:
    ``"material_index"`` (material slot) or the name of an INT face attribute to create.
    ``checked``: the caller guarantees triangles of three distinct vertices; the indices are range-checked
    here with numpy and Blender's ``validate()`` (the slowest step on large meshes) is skipped.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if offset is not None:
        v = v - np.asarray(offset, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
    if checked and len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise GeometryError(f"mesh {name!r}: triangle vertex index out of range 0..{len(v) - 1}")
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(v))
    _set_attribute(mesh, "position", "vector", v.astype(np.float32).ravel(), mesh.vertices, "co")
    mesh.loops.add(3 * len(f))
    _set_attribute(mesh, ".corner_vert", "value", f.ravel(), mesh.loops, "vertex_index")
    mesh.polygons.add(len(f))
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * len(f), 3, dtype=np.int32))
    for key, values in (face_data or {}).items():
        values = np.ascontiguousarray(values, dtype=np.int32)
        attr = mesh.attributes.get(key)
        if attr is None:
            attr = mesh.attributes.new(key, "INT", "FACE")
        attr.data.foreach_set("value", values)
    mesh.update(calc_edges=True)
    if not checked:
        mesh.validate(clean_customdata=False)
    return mesh


def mesh_has_arrays(mesh, vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Does ``mesh`` hold exactly these vertices (as float32) and triangles, in this order?"""
    if len(mesh.vertices) != len(vertices) or len(mesh.polygons) != len(faces) or \
            len(mesh.loops) != 3 * len(faces):
        return False
    co = np.empty(3 * len(vertices), dtype=np.float32)
    corner = np.empty(3 * len(faces), dtype=np.int32)
    pos, cv = mesh.attributes.get("position"), mesh.attributes.get(".corner_vert")
    if pos is not None:
        pos.data.foreach_get("vector", co)
    else:
        mesh.vertices.foreach_get("co", co)
    if cv is not None:
        cv.data.foreach_get("value", corner)
    else:
        mesh.loops.foreach_get("vertex_index", corner)
    return bool(np.array_equal(co, np.asarray(vertices, dtype=np.float32).ravel())
                and np.array_equal(corner, np.asarray(faces, dtype=np.int32).ravel()))


def _set_attribute(mesh, name: str, field: str, values: np.ndarray, fallback, fallback_field: str) -> None:
    """Write a built-in attribute from one buffer through ``mesh.attributes`` (one memcpy: 20-150x faster
    than ``vertices``/``loops.foreach_set`` in Blender 4-5, which go element by element), or through the
    element collection where the attribute is missing."""
    attr = mesh.attributes.get(name)
    if attr is not None:
        attr.data.foreach_set(field, values)
    else:
        fallback.foreach_set(fallback_field, values)


def mesh_world_vertices(obj, scene=None) -> np.ndarray:
    """Object vertices in the BIM frame (float64), false origin added back."""
    me = obj.data
    co = np.empty(3 * len(me.vertices), dtype=np.float32)
    me.vertices.foreach_get("co", co)
    M = np.array(obj.matrix_world, dtype=np.float64)
    out = co.reshape(-1, 3).astype(np.float64) @ M[:3, :3].T + M[:3, 3]
    if scene is not None:
        out += false_origin(scene)
    return out


# --- images -----------------------------------------------------------------------------------------
def load_image(path: str, check_existing: bool = True):
    """A Blender image datablock for a file on disk (reused when already loaded)."""
    return bpy.data.images.load(str(path), check_existing=check_existing)


def add_camera_background(cam_data, image, alpha: float = 0.6, slot: str = "bimloc_photo"):
    """Show ``image`` over the scene when looking through the camera (tagged with ``slot``)."""
    image["bimloc_slot"] = slot
    bg = cam_data.background_images.new()
    bg.image = image
    bg.display_depth = "FRONT"
    bg.frame_method = "STRETCH"
    bg.alpha = alpha
    cam_data.show_background_images = True
    return bg


# --- materials --------------------------------------------------------------------------------------
def new_material(name: str, rgba):
    """A material showing ``rgba`` (linear 0..1) in the viewport (diffuse colour) and in renders."""
    mat = bpy.data.materials.new(name)
    rgba = [float(c) for c in rgba]
    mat.diffuse_color = rgba
    if mat.node_tree is None:  # Blender < 5.0 creates materials without nodes
        mat.use_nodes = True
    bsdf = next((n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = rgba
        bsdf.inputs["Alpha"].default_value = rgba[3]
    if rgba[3] < 1.0 and hasattr(mat, "surface_render_method"):
        mat.surface_render_method = "BLENDED"
    return mat


# --- point clouds, trajectories, similarities (issue 5) ---------------------------------------------
POINTS_NODE_GROUP = "BIMLoc points"
POINTS_MATERIAL = "BIMLoc point colours"
POINT_COLOR_ATTRIBUTE = "Col"


def similarity_to_blender(T: np.ndarray, scene) -> Matrix:
    """Object matrix that applies the BIM-frame similarity ``T`` to data built at the false origin:
    ``Trans(-origin) @ T @ Trans(origin)``."""
    o = false_origin(scene)
    A = np.array(T, dtype=np.float64)
    A[:3, 3] += A[:3, :3] @ o - o
    return Matrix(A.tolist())


def _points_node_group(radius_m: float):
    """The shared geometry-nodes group that shows mesh vertices as points with their colour material."""
    ng = bpy.data.node_groups.get(POINTS_NODE_GROUP)
    if ng is not None:
        for node in ng.nodes:  # the material may have been deleted since
            if node.bl_idname == "GeometryNodeSetMaterial" and node.inputs["Material"].default_value is None:
                node.inputs["Material"].default_value = _points_material()
        return ng
    ng = bpy.data.node_groups.new(POINTS_NODE_GROUP, "GeometryNodeTree")
    ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    radius = ng.interface.new_socket("Radius", in_out="INPUT", socket_type="NodeSocketFloat")
    radius.default_value = radius_m
    ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin, gout = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
    to_points = ng.nodes.new("GeometryNodeMeshToPoints")
    set_mat = ng.nodes.new("GeometryNodeSetMaterial")
    set_mat.inputs["Material"].default_value = _points_material()
    ng.links.new(gin.outputs["Geometry"], to_points.inputs["Mesh"])
    ng.links.new(gin.outputs["Radius"], to_points.inputs["Radius"])
    ng.links.new(to_points.outputs["Points"], set_mat.inputs["Geometry"])
    ng.links.new(set_mat.outputs["Geometry"], gout.inputs["Geometry"])
    return ng


def _points_material():
    mat = bpy.data.materials.get(POINTS_MATERIAL)
    if mat is not None:
        return mat
    mat = bpy.data.materials.new(POINTS_MATERIAL)
    if mat.node_tree is None:  # Blender < 5.0
        mat.use_nodes = True
    nt = mat.node_tree
    for node in list(nt.nodes):
        if node.type != "OUTPUT_MATERIAL":
            nt.nodes.remove(node)
    out = next(n for n in nt.nodes if n.type == "OUTPUT_MATERIAL")
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.attribute_name = POINT_COLOR_ATTRIBUTE
    emit = nt.nodes.new("ShaderNodeEmission")  # scanned colours are already lit
    nt.links.new(attr.outputs["Color"], emit.inputs["Color"])
    nt.links.new(emit.outputs["Emission"], out.inputs["Surface"])
    return mat


def new_points_object(name: str, points: np.ndarray, colors: np.ndarray | None, scene,
                      radius_m: float = 0.01):
    """An (unlinked) object showing BIM-frame ``points`` (minus the false origin) as points with their
    colours: a vertex-only mesh with a POINT colour attribute and a Mesh-to-Points geometry-nodes modifier
    (points render in Cycles and show in every viewport mode)."""
    v = np.asarray(points, dtype=np.float64) - false_origin(scene)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(len(v))
    mesh.vertices.foreach_set("co", v.astype(np.float32).ravel())
    if colors is not None:
        rgba = np.ones((len(v), 4), dtype=np.float32)
        rgba[:, :3] = colors
        attr = mesh.color_attributes.new(POINT_COLOR_ATTRIBUTE, "BYTE_COLOR", "POINT")
        attr.data.foreach_set("color_srgb", rgba.ravel())
        mesh.color_attributes.active_color = attr
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    mod = obj.modifiers.new("BIMLoc points", "NODES")
    mod.node_group = _points_node_group(radius_m)
    set_modifier_input(mod, "Radius", float(radius_m))
    return obj


def _modifier_input_slot(mod, name: str):
    """(holder, key) of a geometry-nodes modifier input named ``name``: ``mod.properties.inputs.<id>``'s
    ``value`` in Blender 5.1+ (inputs are no longer ID properties there), ``mod[<id>]`` before."""
    identifier = mod.node_group.interface.items_tree[name].identifier
    inputs = getattr(getattr(mod, "properties", None), "inputs", None)
    return (getattr(inputs, identifier), "value") if inputs is not None else (mod, identifier)


def set_modifier_input(mod, name: str, value) -> None:
    """Set a geometry-nodes modifier's input by its interface name (Blender 4.2-5.3)."""
    holder, key = _modifier_input_slot(mod, name)
    if key == "value":
        holder.value = value
    else:
        holder[key] = value


def modifier_input(mod, name: str):
    """A geometry-nodes modifier's input value by its interface name (Blender 4.2-5.3)."""
    holder, key = _modifier_input_slot(mod, name)
    return holder.value if key == "value" else holder[key]


def new_path_curve(name: str, positions: np.ndarray, scene):
    """An (unlinked) poly-line curve object through BIM-frame ``positions``."""
    p = np.asarray(positions, dtype=np.float64) - false_origin(scene)
    curve = bpy.data.curves.new(name, "CURVE")
    curve.dimensions = "3D"
    spline = curve.splines.new("POLY")
    spline.points.add(len(p) - 1)
    co = np.ones((len(p), 4), dtype=np.float32)
    co[:, :3] = p
    spline.points.foreach_set("co", co.ravel())
    return bpy.data.objects.new(name, curve)


def animate_camera(obj, frames, poses: np.ndarray, scene, camera: bool = True) -> None:
    """Keyframe ``obj`` (a camera) at each pose (OpenCV camera-to-world, BIM frame) on ``frames``;
    ``camera=False`` keyframes any object at sensor-to-world poses without the camera flip."""
    obj.rotation_mode = "QUATERNION"
    prev = None
    for f, T in zip(frames, poses, strict=True):
        M = blender_matrix_from_pose(T, scene, camera=camera)
        q = M.to_quaternion()
        if prev is not None:
            q.make_compatible(prev)
        prev = q
        obj.location = M.translation
        obj.rotation_quaternion = q
        obj.keyframe_insert("location", frame=float(f))
        obj.keyframe_insert("rotation_quaternion", frame=float(f))


def mesh_world_triangles(obj, scene=None) -> tuple[np.ndarray, np.ndarray]:
    """(vertices in the BIM frame, float64; triangles (M, 3)) of a mesh object."""
    me = obj.data
    me.calc_loop_triangles()
    tris = np.empty(3 * len(me.loop_triangles), dtype=np.int32)
    me.loop_triangles.foreach_get("vertices", tris)
    return mesh_world_vertices(obj, scene), tris.reshape(-1, 3)
