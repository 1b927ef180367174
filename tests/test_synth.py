"""Synthetic corridor scene: layout, IFC, ground truth, and that renders, depth and scans agree with it."""

import json

import cv2
import numpy as np
import pytest

from bimloc_addon.blender_bridge import blender_tools
from bimloc_addon.formats.intrinsics import read_intrinsics
from bimloc_addon.formats.trajectory import read_tum
from bimloc_addon.render.raycast import MeshScene
from bimloc_addon.synth import images, lidar
from bimloc_addon.synth.scene import as_built_from_scene, combined
from bimloc_addon.transforms import rotation_error_rad

pytestmark = pytest.mark.blender

TEXT_FILES = (
    "manifest.json",
    "model.ifc",
    "intrinsics.json",
    "poses_gt.txt",
    "poses_rough.txt",
    "rgb.txt",
    "depth.txt",
    "scans.txt",
    "scans_gt.txt",
    "scans_init.txt",
    "scans_gap.txt",
)


def _manifest(d):
    return json.loads((d / "manifest.json").read_text())


def _list(path):
    rows = [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    return [float(r[0]) for r in rows], [r[1] for r in rows]


@pytest.fixture(scope="module")
def world_scene(synth_corridor_small):
    V, F, owner = combined(as_built_from_scene(synth_corridor_small))
    return MeshScene(V, F, owner)


def test_layout_is_complete_and_consistent(synth_corridor_small):
    d = synth_corridor_small
    m = _manifest(d)
    # (a LiDAR test sharing this scene may have cached its map beside model.ifc: not a scene file)
    on_disk = sorted(p.relative_to(d).as_posix() for p in d.rglob("*")
                     if p.is_file() and not p.parent.name.endswith(".bimloc-cache"))
    assert m["files"] == on_disk
    for name in TEXT_FILES:
        assert (d / name).is_file(), name
    gt, rough = read_tum(d / "poses_gt.txt"), read_tum(d / "poses_rough.txt")
    t_rgb, rgb = _list(d / "rgb.txt")
    t_depth, depth = _list(d / "depth.txt")
    assert len(gt) == len(rough) == len(rgb) == len(depth) == len(m["keyframes"]) >= 8
    assert np.allclose(gt.timestamps, t_rgb) and np.allclose(gt.timestamps, t_depth)
    assert np.allclose(np.diff(gt.timestamps), 1.0)
    for f in rgb + depth:
        assert (d / f).is_file()
    img = cv2.imread(str(d / rgb[0]), cv2.IMREAD_UNCHANGED)
    dep = cv2.imread(str(d / depth[0]), cv2.IMREAD_UNCHANGED)
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert dep.shape == (480, 640) and dep.dtype == np.uint16
    intr = read_intrinsics(d / "intrinsics.json")
    assert (intr.width, intr.height, intr.model) == (640, 480, "opencv") and intr.has_distortion


def test_ifc_hierarchy_storeys_guids_and_georeference(synth_corridor_small):
    import ifcopenshell
    import ifcopenshell.util.element as ue

    f = ifcopenshell.open(str(synth_corridor_small / "model.ifc"))
    assert f.schema == "IFC4"
    (project,) = f.by_type("IfcProject")
    (site,) = f.by_type("IfcSite")
    (building,) = f.by_type("IfcBuilding")
    storeys = f.by_type("IfcBuildingStorey")
    assert len(storeys) >= 2
    assert ue.get_aggregate(site) == project and ue.get_aggregate(building) == site
    assert all(ue.get_aggregate(s) == building for s in storeys)
    for cls in ("IfcWall", "IfcSlab", "IfcDoor", "IfcWindow", "IfcColumn", "IfcStair", "IfcOpeningElement"):
        assert f.by_type(cls), cls
    products = [
        p
        for p in f.by_type("IfcProduct")
        if not p.is_a("IfcOpeningElement") and not p.is_a("IfcSpatialStructureElement")
    ]
    assert all(ue.get_container(p) in storeys for p in products)
    guids = [e.GlobalId for e in f.by_type("IfcRoot")]
    assert len(set(guids)) == len(guids) and all(len(g) == 22 for g in guids)
    (conv,) = f.by_type("IfcMapConversion")
    m = _manifest(synth_corridor_small)
    assert conv.Eastings == m["georeference"]["map_conversion"]["Eastings"]
    assert conv.TargetCRS.Name == m["georeference"]["projected_crs"]["Name"]
    assert f.by_type("IfcSIUnit")[0].Prefix is None  # metres
    moved = next(x for x in m["deviations"] if x["kind"] == "moved")
    assert f.by_guid(moved["guid"]).is_a() == moved["ifc_class"] and moved["distance_m"] == pytest.approx(0.7)
    assert sum(x["kind"] == "clutter" for x in m["deviations"]) >= 3


def test_rough_poses_are_in_the_stated_ranges(synth_corridor_small):
    gt, rough = (
        read_tum(synth_corridor_small / "poses_gt.txt"),
        read_tum(synth_corridor_small / "poses_rough.txt"),
    )
    ang = np.degrees(
        [rotation_error_rad(a[:3, :3], b[:3, :3]) for a, b in zip(gt.poses, rough.poses, strict=True)]
    )
    off = np.linalg.norm(gt.positions - rough.positions, axis=1)
    # TUM files keep 12 quaternion digits and 9 position digits: the ranges hold to far below that.
    assert ang.min() >= 2.0 - 1e-6 and ang.max() <= 5.0 + 1e-6
    assert off.min() >= 0.1 - 1e-6 and off.max() <= 0.3 + 1e-6
    heights = gt.positions[:, 2]
    assert np.all(np.abs(heights - 1.5) < 0.05)
    speed = np.linalg.norm(np.diff(gt.positions, axis=0), axis=1)  # m per 1 s keyframe step
    assert speed.max() < 1.6


def test_degenerate_frames_are_marked_and_really_degenerate(synth_corridor_small, world_scene):
    d = synth_corridor_small
    m = _manifest(d)
    kinds = {x["kind"] for x in m["degenerate_frames"]}
    assert kinds == {"blank_wall", "corner", "clutter"}
    intr = read_intrinsics(d / "intrinsics.json")
    gt = read_tum(d / "poses_gt.txt")
    materials = np.array([mesh["material"] for mesh in as_built_from_scene(d)])  # same order as world_scene
    rays = images.camera_rays(intr)
    for x in m["degenerate_frames"]:
        z = cv2.imread(str(d / x["rgb"].replace("frames/", "depth/")), cv2.IMREAD_UNCHANGED)
        valid = z[z > 0] / 1000.0
        T = gt.poses[int(np.argmin(np.abs(gt.timestamps - x["timestamp"])))]
        d_world = rays @ T[:3, :3].T
        _, face = world_scene.cast(np.broadcast_to(T[:3, 3], d_world.shape), d_world)
        seen = materials[world_scene.face_element[face]]
        if x["kind"] == "blank_wall":  # one wall fills the view, closer than 1 m
            assert valid.max() < 1.0 and np.mean(seen == "wall") > 0.99
        elif x["kind"] == "clutter":  # boxes that are not in the BIM fill much of the view
            assert np.mean(seen == "clutter") > 0.3
        else:  # a corner: walls meeting, close
            assert np.median(valid) < 2.5 and np.mean(seen == "wall") > 0.5
    labelled = {x["timestamp"] for x in m["degenerate_frames"]}
    assert labelled == {k["timestamp"] for k in m["keyframes"] if k["degenerate"]}


def _crease_points(meshes, step_m=0.05):
    """Points every ``step_m`` along the mesh edges where the two faces meet at an angle (box edges)."""
    out = []
    for m in meshes:
        v, f = m["vertices"], np.asarray(m["faces"])
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        by_edge = {}
        for k, tri in enumerate(f):
            for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
                by_edge.setdefault((min(a, b), max(a, b)), []).append(k)
        for (a, b), ks in by_edge.items():
            if len(ks) == 2 and n[ks[0]] @ n[ks[1]] < 0.5:
                k = max(2, int(np.linalg.norm(v[b] - v[a]) / step_m))
                out.append(v[a] + np.linspace(0.05, 0.95, k)[:, None] * (v[b] - v[a]))
    return np.vstack(out)


def test_projected_model_edges_land_on_image_edges(synth_corridor_small, world_scene):
    """Visible edges of the model's boxes project onto edges found in the rendered frames: renders,
    intrinsics and ground-truth poses agree (within ~1.5 px; a 1.5 deg yaw error moves them ~16 px)."""
    d = synth_corridor_small
    intr = read_intrinsics(d / "intrinsics.json")
    gt = read_tum(d / "poses_gt.txt")
    _, rgb = _list(d / "rgb.txt")
    points = _crease_points(as_built_from_scene(d))
    dists, dists_wrong = [], []
    for i in range(0, len(gt), 2):
        T = gt.poses[i]
        gray = cv2.cvtColor(cv2.imread(str(d / rgb[i])), cv2.COLOR_BGR2GRAY)
        edges = cv2.Canny(cv2.GaussianBlur(gray, (5, 5), 1.2), 15, 40)
        dt = cv2.distanceTransform((edges == 0).astype(np.uint8), cv2.DIST_L2, 5)
        uv, front = intr.project_world(T, points)
        ok = front & (uv[:, 0] > 8) & (uv[:, 1] > 8) & (uv[:, 0] < 631) & (uv[:, 1] < 471)
        rays = intr.rays(uv[ok]) @ T[:3, :3].T
        t, _ = world_scene.cast(np.broadcast_to(T[:3, 3], rays.shape), rays)
        visible = np.abs(t - np.linalg.norm(points[ok] - T[:3, 3], axis=1)) < 0.03
        for pose, out in ((T, dists), (_yawed(T, 1.5), dists_wrong)):
            uv_p, _ = intr.project_world(pose, points[ok][visible])
            px = np.rint(np.clip(uv_p, 0, [639, 479])).astype(int)
            out.extend(dt[px[:, 1], px[:, 0]])
    dists, dists_wrong = np.array(dists), np.array(dists_wrong)
    assert len(dists) >= 500
    assert np.median(dists) <= 1.5 and np.mean(dists <= 3.0) > 0.7
    assert np.median(dists_wrong) > 3 * max(np.median(dists), 1.0)


def _yawed(T, deg):
    from bimloc_addon.transforms import axis_rotation

    out = T.copy()
    out[:3, :3] = axis_rotation("z", np.radians(deg)) @ T[:3, :3]
    return out


def test_depth_png_agrees_with_the_raycaster(synth_corridor_small, world_scene):
    d = synth_corridor_small
    intr = read_intrinsics(d / "intrinsics.json")
    gt = read_tum(d / "poses_gt.txt")
    _, depth = _list(d / "depth.txt")
    rays = images.camera_rays(intr)
    for i in (0, len(gt) // 2, len(gt) - 1):
        mm = cv2.imread(str(d / depth[i]), cv2.IMREAD_UNCHANGED).astype(np.float64)
        z = images.depth_image(world_scene, intr, gt.poses[i], rays)
        valid = mm > 0
        assert valid.mean() > 0.8
        assert np.all(z[valid] > 0)
        resid = mm[valid] / 1000.0 - z[valid]
        sigma = 0.0025 * z[valid] ** 2 + 0.0005  # the stated noise plus mm quantisation
        assert np.mean(np.abs(resid) < 4 * sigma) > 0.999
        assert abs(np.mean(resid / sigma)) < 0.1


def test_vlp16_scans_have_16_rings_and_3cm_noise(synth_corridor_small, world_scene):
    d = synth_corridor_small
    m = _manifest(d)
    t_scans, files = _list(d / "scans.txt")
    gt = read_tum(d / "scans_gt.txt")
    assert np.allclose(gt.timestamps, t_scans) and np.allclose(np.diff(t_scans), 0.1)
    t_gap, _ = _list(d / "scans_gap.txt")
    gaps = np.diff(t_gap)
    assert gaps.max() == pytest.approx(m["lidar"]["gap_variant"]["gap_s"] + 0.1, abs=1e-6)
    init = read_tum(d / "scans_init.txt")
    assert 0.05 < np.linalg.norm(init.positions[0] - gt.positions[0]) < 0.5
    resid = []
    for k in (0, len(files) - 1):
        scan = lidar.read_pcd(d / files[k])
        assert set(np.unique(scan["ring"])) == set(range(16))
        assert 20000 < len(scan["points"]) <= 16 * 1800
        T = gt.poses[k]
        r = np.linalg.norm(scan["points"], axis=1)
        dirs = (scan["points"] / r[:, None]) @ T[:3, :3].T
        t, _ = world_scene.cast(np.broadcast_to(T[:3, 3], dirs.shape), dirs)
        elev = np.degrees(np.arcsin(scan["points"][:, 2] / r))
        assert np.allclose(elev, lidar.ELEVATIONS_DEG[scan["ring"]], atol=0.2)
        resid.append(r - t)
    resid = np.concatenate(resid)
    resid = resid[np.abs(resid) < 0.3]  # grazing rays near edges may hit another surface
    assert np.std(resid) == pytest.approx(0.03, rel=0.1) and abs(np.mean(resid)) < 0.003


def test_same_seed_gives_the_same_text_files(synth_corridor_small, tmp_path):
    from bimloc_addon.synth.presets import generate

    generate("corridor", tmp_path, seed=0, small=True, render_views=blender_tools().render_views)
    for name in TEXT_FILES:
        assert (tmp_path / name).read_bytes() == (synth_corridor_small / name).read_bytes(), name
    _, files = _list(tmp_path / "scans.txt")
    assert (tmp_path / files[3]).read_bytes() == (synth_corridor_small / files[3]).read_bytes()
