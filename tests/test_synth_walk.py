"""``synth --preset walk``: a walk through a real IFC (shared/data), its poses, free-space path and
as-built world. One small walk (SmallModelIfc2x3, Workbench) is written per session and shared."""

import hashlib
import json

import numpy as np
import pytest

from bimloc_addon.blender_bridge import blender_tools
from bimloc_addon.errors import BimlocError, InputError

SWITCHES = ["moved-wall", "furniture", "people", "missing-floor", "ceiling"]
MODELS = ["AC20-FZK-Haus", "duplex", "IfcOpenHouse_IFC4", "House", "SmallModelIfc2x3"]


@pytest.fixture(scope="module")
def walk_small(shared_data, tmp_path_factory):
    from bimloc_addon.synth.walk_preset import write_walk

    out = tmp_path_factory.mktemp("walk_small")
    src = shared_data / "ifc" / "SmallModelIfc2x3.ifc"
    write_walk(src, out, seed=3, small=True, engine="workbench", as_built=SWITCHES, keyframes=5, scans=12,
               render_views=blender_tools().render_views)
    return out, src


def _manifest(d):
    return json.loads((d / "manifest.json").read_text())


def _planned_scene(d):
    from bimloc_addon.bim.model import load_model
    from bimloc_addon.render.raycast import MeshScene
    from bimloc_addon.synth.scene import combined, planned_meshes

    m = _manifest(d)
    planned = planned_meshes(load_model(d / "model.ifc"), m["model"]["element_kinds"])
    return planned, MeshScene(*combined(planned))


@pytest.mark.blender
@pytest.mark.slow
def test_walk_writes_a_complete_scene(walk_small):
    from bimloc_addon.formats.trajectory import read_tum

    d, _ = walk_small
    m = _manifest(d)
    assert m["preset"] == "walk" and m["storey"]["name"] == "Level 0"
    assert all((d / f).is_file() for f in m["files"])
    gt, rough = read_tum(d / "poses_gt.txt"), read_tum(d / "poses_rough.txt")
    assert (
        len(gt.poses)
        == len(rough.poses)
        == m["camera"]["n_keyframes"]
        == 5 - m["camera"]["dropped_keyframes"]
    )
    assert m["camera"]["dropped_keyframes"] <= 1
    err = [k["rough_error_deg"] for k in m["keyframes"]]
    assert 2.0 - 1e-6 <= min(err) and max(err) <= 5.0 + 1e-6
    # camera 1.5 m (+- gait bob) above the storey's floor
    assert np.all(np.abs(gt.positions[:, 2] - m["storey"]["floor_z_m"] - 1.5) < 0.05)
    assert m["lidar"]["n_scans"] == 12 and len(read_tum(d / "scans_gt.txt").poses) == 12
    import cv2

    img = cv2.imread(str(d / m["keyframes"][0]["rgb"]))
    assert img.shape == (240, 320, 3) and img.std() > 5  # a real render, not a blank frame


@pytest.mark.blender
@pytest.mark.slow
def test_path_stays_in_free_space(walk_small):
    """No camera or LiDAR pose inside or against a wall: every one is >= 0.25 m from the as-planned
    surfaces and has the storey's floor under it."""
    from bimloc_addon.formats.trajectory import read_tum

    d, _ = walk_small
    m = _manifest(d)
    _, scene = _planned_scene(d)
    for name in ("poses_gt.txt", "scans_gt.txt"):
        p = read_tum(d / name).positions
        closest, _ = scene.closest_points(p)
        assert np.linalg.norm(closest - p, axis=1).min() >= 0.25, name
        t, face = scene.cast(p, np.tile([0.0, 0.0, -1.0], (len(p), 1)))
        assert (face >= 0).all() and np.allclose(p[:, 2] - t, m["storey"]["floor_z_m"], atol=0.02), name
    poly = np.array(m["route"]["polyline_xy_m"])
    assert m["route"]["min_clearance_m"] >= 0.25 and len(poly) >= 2


@pytest.mark.blender
@pytest.mark.slow
def test_manifest_poses_project_like_blender(walk_small, bpy_scene, addon):
    """BIM wall corners through the manifest's GT poses and intrinsics (engine) land where Blender's own
    camera, built as the renderer builds it, projects them (world_to_camera_view)."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    from bimloc_addon.formats.intrinsics import read_intrinsics
    from bimloc_addon.formats.trajectory import read_tum

    convert = addon.operators.convert
    d, _ = walk_small
    planned, _ = _planned_scene(d)
    intr = read_intrinsics(d / "intrinsics.json")
    pin = intr.covering_pinhole()  # what Blender renders before the distortion remap
    corners = np.unique(np.vstack([p["vertices"] for p in planned if p["material"] == "wall"]), axis=0)
    convert.set_false_origin(bpy_scene, np.vstack([p["vertices"] for p in planned]).mean(0))
    cam = convert.new_camera_object("WalkCam", pin, np.eye(4), bpy_scene, bpy_scene.collection)
    bpy_scene.camera = cam
    checked = 0
    for T in read_tum(d / "poses_gt.txt").poses:
        cam.matrix_world = convert.blender_matrix_from_pose(T, bpy_scene)
        px, ok = intr.project_world(T, corners)
        # only corners inside the rendered pinhole view (the radial polynomial folds far off-axis points
        # back into the image, so the distorted projection alone cannot tell)
        pp, _ = pin.project_world(T, corners)
        inside = (
            ok & (px[:, 0] > 5) & (px[:, 0] < intr.width - 5) & (px[:, 1] > 5) & (px[:, 1] < intr.height - 5)
        )
        inside &= (pp[:, 0] > 0) & (pp[:, 0] < pin.width) & (pp[:, 1] > 0) & (pp[:, 1] < pin.height)
        for p, q in zip(corners[inside][:6], px[inside][:6], strict=True):
            ndc = world_to_camera_view(bpy_scene, cam, Vector((p - convert.false_origin(bpy_scene)).tolist()))
            blender = np.array([ndc.x * pin.width - 0.5, (1.0 - ndc.y) * pin.height - 0.5])
            engine = intr.undistort_px(q[None], pin)[0]  # the distorted pixel back in the render's pinhole
            assert np.abs(blender - engine).max() < 0.05, (blender, engine)
            checked += 1
    assert checked >= 6


@pytest.mark.blender
@pytest.mark.slow
def test_as_built_changes_the_scanned_world_not_the_ifc(walk_small):
    """model.ifc is the input byte for byte; the scans see the moved wall, furniture and people that the
    as-planned model lacks, and fit the as-built world the manifest describes."""
    import open3d as o3d

    from bimloc_addon.render.raycast import MeshScene
    from bimloc_addon.synth.scene import as_built_from_scene, combined

    d, src = walk_small
    m = _manifest(d)
    assert (
        hashlib.sha256((d / "model.ifc").read_bytes()).digest() == hashlib.sha256(src.read_bytes()).digest()
    )
    kinds = {x["kind"] for x in m["deviations"]}
    assert {"moved", "clutter", "person", "suspended_ceiling"} <= kinds, kinds
    assert set(m["as_built"]["switches"]) == set(SWITCHES)
    # SmallModel's slab covers its floor: no floor plane, and the manifest says why
    assert "floor_plane" not in kinds and "slabs cover" in m["as_built"]["skipped"]["missing-floor"]
    pts = np.asarray(o3d.io.read_point_cloud(str(d / "cloud_gt.ply")).points)
    _, planned = _planned_scene(d)
    built = MeshScene(*combined(as_built_from_scene(d)))
    d_plan = np.linalg.norm(planned.closest_points(pts)[0] - pts, axis=1)
    d_built = np.linalg.norm(built.closest_points(pts)[0] - pts, axis=1)
    assert np.median(d_built) < 0.03 and np.percentile(d_built, 99) < 0.12
    off = d_plan > 0.15  # points the BIM cannot explain
    assert off.mean() > 0.05
    assert np.median(d_built[off]) < 0.05  # ... that the as-built world does explain


def test_bad_walk_inputs_are_clear_errors(shared_data, tmp_path):
    from bimloc_addon.synth.walk_preset import write_walk

    src = shared_data / "ifc" / "SmallModelIfc2x3.ifc"
    with pytest.raises(InputError, match="unknown --as-built"):
        write_walk(src, tmp_path / "a", as_built=["moved-walls"])
    with pytest.raises(InputError, match="not found"):
        write_walk(tmp_path / "none.ifc", tmp_path / "b")
    with pytest.raises(InputError, match="--look"):
        write_walk(src, tmp_path / "c", look="glossy")
    with pytest.raises(InputError, match="no storey 'Attic'.*Level 0"):
        write_walk(src, tmp_path / "d", storey="Attic")


@pytest.mark.slow
@pytest.mark.parametrize("name", MODELS)
def test_route_through_every_dev_model(shared_data, name):
    """Every dev IFC gets a storey, a floor plan and a route of several metres in free space, with the
    doors it passes opened (no Blender: plan and route only)."""
    import dataclasses

    from bimloc_addon.bim.model import load_model
    from bimloc_addon.synth.route import route
    from bimloc_addon.synth.walk_preset import pick_storey
    from bimloc_addon.synth.walk_world import doors_passed, route_samples

    full = load_model(shared_data / "ifc" / f"{name}.ifc", exclude_classes=("IfcOpeningElement",))
    model = dataclasses.replace(full, meshes=[m for m in full.meshes if m.element.ifc_class != "IfcSpace"])
    plan, _ = pick_storey(model, full, None)
    poly, stops = route(plan, 8, np.random.default_rng(0))
    samples = route_samples(poly)
    assert np.linalg.norm(np.diff(poly, axis=0), axis=1).sum() > 3.0
    # free to within one grid cell (the legs run between cell centres)
    assert plan.is_free(samples).mean() > 0.99 and plan.clearance_at(samples).min() >= 0.3 - plan.cell_m
    if name in ("AC20-FZK-Haus", "duplex", "House"):  # several rooms: the route goes through doorways
        assert len(stops) >= 3 and doors_passed(model, samples, plan)
    if name == "duplex":  # --storey picks another storey, with its own floor height
        upper, _ = pick_storey(model, full, "level 2")
        assert upper.storey == "Level 2" and upper.floor_z > plan.floor_z + 2.5
        poly2, _ = route(upper, 4, np.random.default_rng(0))
        assert upper.clearance_at(route_samples(poly2)).min() >= 0.3 - upper.cell_m


def test_walk_needs_a_model():
    from bimloc_addon.synth.presets import generate

    with pytest.raises(BimlocError, match="model"):
        generate("walk", "/nonexistent-out", seed=0)


@pytest.mark.blender
@pytest.mark.slow
def test_degenerate_keyframes_are_real_and_the_others_show_two_directions(walk_small):
    """The labelled keyframes see what their label says (raycast of the as-built world); every other
    keyframe shows >= 2 vanishing directions of BIM edges at the pose written to poses_gt.txt."""
    from bimloc_addon.formats.intrinsics import read_intrinsics
    from bimloc_addon.formats.trajectory import read_tum
    from bimloc_addon.render.raycast import MeshScene
    from bimloc_addon.synth import images
    from bimloc_addon.synth.scene import as_built_from_scene, combined
    from bimloc_addon.synth.walk_views import ViewChecker

    d, _ = walk_small
    m = _manifest(d)
    assert {x["kind"] for x in m["degenerate_frames"]} == {"blank_wall", "corner", "clutter"}
    intr = read_intrinsics(d / "intrinsics.json")
    gt = read_tum(d / "poses_gt.txt")
    world = as_built_from_scene(d)
    built = MeshScene(*combined(world))
    materials = np.array([w["material"] for w in world])
    _, planned = _planned_scene(d)
    checker = ViewChecker(planned, built, materials, intr)
    rays = images.camera_rays(intr)
    for k, T in zip(m["keyframes"], gt.poses, strict=True):
        d_world = rays @ T[:3, :3].T
        t, face = built.cast(np.broadcast_to(T[:3, 3], d_world.shape), d_world)
        z = t * rays[:, 2]
        seen = materials[built.face_element[np.maximum(face, 0)]]
        if k["degenerate"] == "blank_wall":
            assert (face >= 0).all() and z.max() < 1.3 and np.mean(seen == "wall") > 0.99
        elif k["degenerate"] == "clutter":
            assert np.mean(seen == "clutter") > 0.25
        elif k["degenerate"] == "corner":
            assert np.median(z) < 2.5 and np.mean(seen == "wall") > 0.9
            assert len(checker.vanishing_directions(T)) <= 1
        else:
            assert len(checker.vanishing_directions(T)) >= 2 and len(k["vanishing_directions"]) >= 2


def test_looks_restyle_the_render_materials_only(shared_data):
    """as-is takes the IFC's colours face by face, pale gives low-contrast pastels; geometry unchanged."""
    from bimloc_addon.bim.model import load_model
    from bimloc_addon.synth.scene import planned_meshes
    from bimloc_addon.synth.walk_look import restyle
    from bimloc_addon.synth.walk_world import kind_of

    model = load_model(shared_data / "ifc" / "IfcOpenHouse_IFC4.ifc")
    world = planned_meshes(model, {e.guid: kind_of(e.ifc_class) for e in model.elements})
    n_faces = sum(len(w["faces"]) for w in world)
    ifc_rgb = {tuple(np.round(x["rgba"][:3], 4)) for x in model.materials}
    rng = np.random.default_rng(0)
    asis, mats = restyle(world, model, "as-is", rng)
    assert sum(len(w["faces"]) for w in asis) == n_faces
    used = {w["material"] for w in asis}
    assert len(used) >= 4 and all(tuple(np.round(mats[u]["rgba"][:3], 4)) in ifc_rgb for u in used)
    pale, mats = restyle(world, model, "pale", rng)
    walls = [np.array(mats[w["material"]]["rgba"][:3]) for w in pale if w["material"].startswith("pale:wall")]
    assert (
        len(walls) > 5
        and np.ptp(np.array(walls), axis=0).max() <= 0.07 + 1e-9
        and min(w.min() for w in walls) > 0.75
    )


def test_motion_blur_spreads_an_edge_along_the_motion_only():
    from bimloc_addon.synth.walk_preset import _exposures, _motion_blur

    img = np.zeros((40, 60, 3), np.float32)
    img[:, 30:] = 200.0
    out = _motion_blur(img, np.array([6.0, 0.0]))
    row = out[20, :, 0]
    ramp = np.flatnonzero((row > 1) & (row < 199))
    assert 4 <= len(ramp) <= 7 and np.all(np.diff(row) >= -1e-3)  # a monotonic ramp about 6 px wide
    assert np.allclose(_motion_blur(img, np.array([0.0, 6.0])), img)  # motion along the edge: no change
    ev = _exposures(np.arange(0.0, 30.0), seed=1)
    assert np.abs(ev).max() <= 0.5 and np.ptp(ev) > 0.3
