"""Render views of engine meshes with Blender (Cycles on CPU or Workbench), batched in one process.

Plain functions for operators and, handed over as ``BlenderTools.render_views``, for the engine.
Everything is built in a private scene that is removed afterwards, with every datablock it created, so
this can run inside the user's Blender. In background mode the render result has no pixels, so each
view is written to its output file (PNG, 8-bit RGB, ``Standard`` view transform) for the caller to read.
"""

from __future__ import annotations

import bpy
import numpy as np

from . import convert

DEFAULT_MATERIAL = {"rgba": (0.8, 0.8, 0.8, 1.0), "texture": 0.15, "roughness": 0.8}
TEXTURE_PX = 256
TILE_M = 2.0  # one texture tile covers 2 m x 2 m


def render_views(
    meshes,
    intrinsics,
    poses,
    out_paths,
    engine: str = "workbench",
    samples: int = 5,
    materials: dict | None = None,
    lights=(),
    ambient: float = 0.3,
    exposure: float = 0.0,
    seed: int = 0,
    bounces: int = 1,
    view_meshes=None,
    progress=None,
    cancelled=None,
) -> list[str]:
    """Render one image per pose and write it to the matching path in ``out_paths``.

    ``meshes``: dicts with ``name``, ``vertices`` (N,3 float64, BIM frame, metres), ``faces`` (M,3) and
    ``material`` (a key of ``materials``) or ``rgba``. ``materials``: name -> {"rgba", "texture" (0..1
    relative amplitude of a procedural noise texture), "roughness"}. ``intrinsics``: a pinhole
    ``Intrinsics`` (distortion is not rendered: render a covering pinhole and remap). ``samples``: Cycles
    samples per pixel, or Workbench anti-aliasing samples (1 = FXAA only, else 5, 8, 11, 16 or 32).
    ``poses``: camera-to-world 4x4 (OpenCV axes). ``lights``: dicts with ``position`` (BIM, m) and
    ``power_w``, optionally ``type`` ("POINT", default, with ``radius_m``; or "AREA", a panel facing
    down, with ``size_m`` (x, y)) (Cycles only). ``engine``: "cycles" or "workbench"; ``bounces``: Cycles
    light bounces (0 = direct light only, fastest). ``view_meshes``: optional list (one per pose) of
    further meshes shown only in that view (people walking, say). Returns the paths.
    """
    if len(poses) != len(out_paths):
        raise ValueError(f"render_views: {len(poses)} poses but {len(out_paths)} output paths")
    materials = materials or {}
    created = {
        "objects": [],
        "meshes": [],
        "materials": [],
        "lights": [],
        "cameras": [],
        "worlds": [],
        "images": [],
    }
    scene = bpy.data.scenes.new("bimloc_render")
    try:
        all_v = [np.asarray(m["vertices"], dtype=np.float64) for m in meshes]
        origin = np.vstack(all_v).mean(axis=0) if all_v else np.zeros(3)
        if view_meshes is not None and len(view_meshes) != len(poses):
            raise ValueError(f"render_views: {len(view_meshes)} view_meshes lists for {len(poses)} poses")
        convert.set_false_origin(scene, origin)
        _setup_render(scene, engine, samples, seed, exposure, bounces)
        _add_world(scene, ambient, created)
        mat_blocks: dict = {}
        for m in meshes:
            _add_mesh(m, origin, scene, materials, mat_blocks, seed, created)
        for i, light in enumerate(lights):
            _add_light(scene, i, light, origin, created)
        cam = _add_camera(scene, intrinsics, created)
        for i, (T, path) in enumerate(zip(poses, out_paths, strict=True)):
            if cancelled is not None and cancelled():
                break
            cam.matrix_world = convert.blender_matrix_from_pose(np.asarray(T, dtype=np.float64), scene)
            scene.render.filepath = str(path)
            extra = [
                _add_mesh(m, origin, scene, materials, mat_blocks, seed, created)
                for m in (view_meshes[i] if view_meshes is not None else ())
            ]
            bpy.ops.render.render(write_still=True, scene=scene.name)
            for obj, me in extra:  # objects that move between views: only in their own view
                created["objects"].remove(obj)
                created["meshes"].remove(me)
                bpy.data.objects.remove(obj, do_unlink=True)
                bpy.data.meshes.remove(me)
            if progress is not None:
                progress(i + 1, len(poses), f"rendered {path}")
    finally:
        _remove_created(created, scene)
    return [str(p) for p in out_paths]


def _add_world(scene, ambient: float, created: dict) -> None:
    """A world of uniform white sky light at strength ``ambient``."""
    world = bpy.data.worlds.new("bimloc_render_world")
    created["worlds"].append(world)
    world.color = (ambient, ambient, ambient)
    world.use_nodes = True
    bg = world.node_tree.nodes.get("Background")
    if bg is not None:
        bg.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
        bg.inputs["Strength"].default_value = ambient
    scene.world = world


def _add_light(scene, i: int, light: dict, origin: np.ndarray, created: dict) -> None:
    """Light ``i`` (see ``render_views``) at its BIM position less the false ``origin`` (m)."""
    kind = str(light.get("type", "POINT")).upper()
    ld = bpy.data.lights.new(f"bimloc_light_{i}", kind)
    ld.energy = float(light.get("power_w", 100.0))
    if kind == "AREA":  # a soft panel facing down (-Z), size_m across
        ld.shape = "RECTANGLE"
        ld.size, ld.size_y = (float(x) for x in light.get("size_m", (1.0, 1.0)))
    else:
        ld.shadow_soft_size = float(light.get("radius_m", 0.1))
    created["lights"].append(ld)
    lo = bpy.data.objects.new(f"bimloc_light_{i}", ld)
    lo.location = tuple(np.asarray(light["position"], dtype=np.float64) - origin)
    created["objects"].append(lo)
    scene.collection.objects.link(lo)


def _add_camera(scene, intrinsics, created: dict):
    """The scene's camera for ``intrinsics`` (clipping 0.05 to 500 m); posed per view by the caller."""
    cam = convert.new_camera_object("bimloc_render_camera", intrinsics, np.eye(4), scene, scene.collection)
    created["cameras"].append(cam.data)
    created["objects"].append(cam)
    cam.data.clip_start, cam.data.clip_end = 0.05, 500.0
    scene.camera = cam
    return cam


def _remove_created(created: dict, scene) -> None:
    """Remove every data-block listed in ``created`` and the render ``scene``."""
    for obj in created["objects"]:
        bpy.data.objects.remove(obj, do_unlink=True)
    for kind in ("meshes", "materials", "lights", "cameras", "worlds", "images"):
        coll = getattr(bpy.data, kind)
        for block in created[kind]:
            coll.remove(block)
    bpy.data.scenes.remove(scene)


def _workbench_aa(samples: int) -> str:
    """Workbench anti-aliasing setting for a sample count (1: FXAA only)."""
    for n in (5, 8, 11, 16):
        if samples <= n:
            return "FXAA" if samples <= 1 else str(n)
    return "32"


def _add_mesh(m: dict, origin, scene, materials: dict, mat_blocks: dict, seed: int, created: dict):
    """Link one engine mesh (with its material, made once per key) into ``scene``; return (object, mesh)."""
    v = np.asarray(m["vertices"], dtype=np.float64)
    key = m.get("material") or f"rgba:{tuple(m.get('rgba', DEFAULT_MATERIAL['rgba']))}"
    if key not in mat_blocks:
        spec = {**DEFAULT_MATERIAL, **materials.get(key, {})}
        if "rgba" in m and key.startswith("rgba:"):
            spec["rgba"] = tuple(m["rgba"])
        mat_blocks[key] = _material(f"bimloc_{key}", spec, seed + len(mat_blocks), created)
    me = convert.mesh_from_arrays(f"bimloc_{m['name']}", v, m["faces"], offset=origin)
    _triplanar_uvs(me, v - origin, np.asarray(m["faces"]).reshape(-1, 3))
    me.materials.append(mat_blocks[key])
    me.polygons.foreach_set("use_smooth", np.zeros(len(me.polygons), dtype=bool))
    created["meshes"].append(me)
    obj = bpy.data.objects.new(f"bimloc_{m['name']}", me)
    created["objects"].append(obj)
    scene.collection.objects.link(obj)
    return obj, me


def _setup_render(scene, engine: str, samples: int, seed: int, exposure: float, bounces: int) -> None:
    r = scene.render
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGB"
    r.image_settings.color_depth = "8"
    r.use_file_extension = False
    r.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = exposure
    if engine == "cycles":
        r.engine = "CYCLES"
        c = scene.cycles
        c.device = "CPU"
        c.samples = samples
        c.use_adaptive_sampling = False
        c.use_denoising = False
        c.seed = seed
        c.max_bounces = c.diffuse_bounces = bounces
        c.glossy_bounces = min(bounces, 1)
        c.transmission_bounces = c.volume_bounces = c.transparent_max_bounces = 0
        c.caustics_reflective = c.caustics_refractive = False
    elif engine == "workbench":
        r.engine = "BLENDER_WORKBENCH"
        s = scene.display.shading
        s.light, s.color_type = "STUDIO", "TEXTURE"
        s.show_cavity, s.cavity_type = True, "WORLD"
        s.show_specular_highlight = False
        scene.display.render_aa = _workbench_aa(samples)
    else:
        raise ValueError(f"engine must be 'cycles' or 'workbench', not {engine!r}")


def _material(name: str, spec: dict, seed: int, created: dict):
    """Material whose base colour is ``rgba`` times a tileable noise image (procedural, seeded) mapped by
    the mesh's triplanar UVs; Workbench shows it in TEXTURE colour mode, Cycles through the Principled
    BSDF."""
    rgba = tuple(float(c) for c in spec["rgba"])
    mat = bpy.data.materials.new(name)
    created["materials"].append(mat)
    mat.diffuse_color = rgba
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Roughness"].default_value = float(spec.get("roughness", 0.8))
    img = bpy.data.images.new(name, TEXTURE_PX, TEXTURE_PX, alpha=False)
    created["images"].append(img)
    img.pixels.foreach_set(_noise_texture(rgba, float(spec.get("texture", 0.0)), seed).ravel())
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Linear"
    links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    nodes.active = tex
    return mat


def _noise_texture(rgba, strength: float, seed: int) -> np.ndarray:
    """(TEXTURE_PX, TEXTURE_PX, 4) float32 RGBA: the colour modulated by tileable 1/f noise of relative
    amplitude ``strength`` (FFT-filtered white noise, so it repeats seamlessly every TILE_M metres)."""
    rng = np.random.default_rng(seed)
    n = TEXTURE_PX
    white = rng.standard_normal((n, n))
    f = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n)))
    spectrum = np.where(f > 0, 1.0 / np.maximum(f, 1.0 / n) ** 1.2, 0.0)
    field = np.real(np.fft.ifft2(np.fft.fft2(white) * spectrum))
    field /= max(np.abs(field).max(), 1e-9)
    grain = rng.standard_normal((n, n)) * 0.25
    mod = 1.0 + strength * np.clip(field + grain * 0.5, -1.5, 1.5)
    out = np.empty((n, n, 4), dtype=np.float32)
    for c in range(3):
        out[..., c] = np.clip(rgba[c] * mod, 0.0, 1.0)
    out[..., 3] = 1.0
    return out


def _triplanar_uvs(mesh, vertices: np.ndarray, faces: np.ndarray) -> None:
    """UVs from world coordinates on the plane across each face's dominant normal axis (TILE_M per tile)."""
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    axis = np.argmax(np.abs(normal), axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]  # (M, 2) coordinates kept per face
    uv = np.take_along_axis(tri, keep[:, None, :].repeat(3, axis=1), axis=2) / TILE_M
    layer = mesh.uv_layers.new(name="UVMap")
    layer.data.foreach_set("uv", uv.astype(np.float32).ravel())
