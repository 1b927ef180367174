"""Global alignment without picks (align_global): two-room worlds where the answer is unique or cannot be
told apart, a real IFC walk through the CLI, rotation warnings for poor picks."""

import json
from pathlib import Path

import numpy as np
import pytest

from bench.align_world import Building, moved, random_slam_frame, scan_walk
from bimloc_addon import align, align_global, cli
from bimloc_addon.formats.clouds import PointCloud, write_cloud
from bimloc_addon.formats.trajectory import Trajectory, write_tum
from bimloc_addon.meshes import box_mesh
from bimloc_addon.transforms import make_pose, rotation_angle, rotvec_to_matrix

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def two_rooms(second_length: float) -> Building:
    """Two closed rooms 6 x 4 m and ``second_length`` x 4 m (walls 0.2 m, floor and ceiling slabs, 3 m
    high), 2 m apart; a column in the first corner of each room and a wall stub off its north wall."""
    parts = []
    for x0, L in ((0.0, 6.0), (8.2, second_length)):
        x1 = x0 + L
        parts += [("IfcWall", (x0 - 0.2, -0.2, 0), (x0, 4.2, 3.0)),
                  ("IfcWall", (x1, -0.2, 0), (x1 + 0.2, 4.2, 3.0)),
                  ("IfcWall", (x0, -0.2, 0), (x1, 0, 3.0)), ("IfcWall", (x0, 4.0, 0), (x1, 4.2, 3.0)),
                  ("IfcSlab", (x0 - 0.2, -0.2, -0.3), (x1 + 0.2, 4.2, 0)),
                  ("IfcSlab", (x0 - 0.2, -0.2, 3.0), (x1 + 0.2, 4.2, 3.3)),
                  ("IfcColumn", (x0 + 1.0, 1.0, 0), (x0 + 1.4, 1.4, 3.0)),
                  ("IfcWall", (x0 + 4.0, 2.6, 0), (x0 + 4.2, 4.0, 3.0))]  # a wall stub: no half-turn symmetry
    verts, faces, cls, n = [], [], [], 0
    for c, lo, hi in parts:
        v, f = box_mesh(lo, hi)
        verts.append(v)
        faces.append(f + n)
        cls += [c] * len(f)
        n += len(v)
    return Building("two rooms", np.vstack(verts), np.vstack(faces), np.array(cls), [("Ground", 0.0)])


def global_map(b: Building) -> align_global.GlobalMap:
    pts, nrm = align.sample_mesh(b.vertices, b.faces, spacing_m=0.1, seed=1)
    solid = np.isin(b.face_class, align_global.SOLID_CLASSES)
    return align_global.GlobalMap(pts, nrm, b.vertices, b.faces[solid])


def walk_and_frame(b: Building, seed: int):
    rng = np.random.default_rng(seed)
    walk = scan_walk(b, rng, step_m=1.0, az_step_deg=4.0, el_step_deg=5.0, max_len_m=12.0)
    T = random_slam_frame(rng)
    return walk, T, *moved(walk, T)


def error(M, T, at):
    E = M @ T  # identity when M undoes T
    return np.linalg.norm(align.transform_points(E, at[None])[0] - at), np.degrees(rotation_angle(E[:3, :3]))


@pytest.mark.slow
def test_unique_world_is_found_and_confident():
    b = two_rooms(7.5)  # the second room is longer: only one placement fits
    walk, T, src, sensor = walk_and_frame(b, 3)
    g = align_global.global_align(src, global_map(b), sensor=sensor)
    d, a = error(g.result.matrix, T, walk.points.mean(axis=0))
    assert d < 0.05 and a < 1.0
    assert not g.result.ambiguous and g.result.confidence >= align_global.AMBIGUOUS_MARGIN
    assert g.result.fitness > 0.8 and len(g.result.hypotheses) >= 2
    data = g.result.to_dict()
    assert {"confidence", "ambiguous", "hypotheses"} <= set(data)
    assert data["hypotheses"][0]["score"] > data["hypotheses"][1]["score"]


@pytest.mark.slow
def test_identical_rooms_are_reported_ambiguous_and_one_pair_decides():
    b = two_rooms(6.0)  # two identical rooms: the cloud of one fits the other as well
    walk, T, src, sensor = walk_and_frame(b, 4)
    g = align_global.global_align(src, global_map(b), sensor=sensor)
    res = g.result
    assert res.ambiguous and res.confidence < align_global.AMBIGUOUS_MARGIN
    assert "second-best" in res.ambiguity
    errs = [error(np.array(h["matrix"]), T, walk.points.mean(axis=0)) for h in res.hypotheses]
    good = [k for k, (d, a) in enumerate(errs) if d < 0.05 and a < 1.0]
    assert good, f"the right alignment is among the rivals: {errs}"
    # The two best are the two rooms, 8.2 m apart.
    first, second = (np.array(h["matrix"]) for h in res.hypotheses[:2])
    shift = np.linalg.norm(first[:2, 3] - second[:2, 3])
    assert shift > 4.0
    # One picked pair (a cloud point and where it is in the BIM) picks the right one.
    p_bim = walk.points[0]
    p_src = align.transform_points(T, p_bim[None])[0]
    assert align_global.choose_by_pair(res.hypotheses, p_src, p_bim) in good


def test_levelling_a_tilted_cloud():
    b = two_rooms(7.5)
    walk, T, src, _ = walk_and_frame(b, 5)
    tilt = make_pose(rotvec_to_matrix([np.radians(6.0), np.radians(-4.0), 0.0]), [0, 0, 0])
    L = align_global.level_rotation(align.transform_points(tilt, src))
    up = L @ tilt[:3, :3] @ T[:3, :3] @ [0, 0, 1.0]  # BIM up as seen in the levelled cloud
    assert np.degrees(np.arccos(np.clip(up[2], -1, 1))) < 0.5


def test_rotation_warnings_for_poor_picks():
    line = np.array([[0, 0, 0], [5, 0.05, 0], [10, 0.1, 0.02]])
    w = align.rotation_warnings(line)
    assert w and "nearly collinear" in w[0]
    small = np.array([[0, 0, 0], [0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]])
    assert "spread over only 0.50 m" in align.rotation_warnings(small)[0]
    spread = np.array([[0, 0, 0], [12, 10, 0], [12, 0, 3.2], [0, 10, 3.2]])
    assert align.rotation_warnings(spread) == []
    res = align.solve_pairs(line + [0, 0, 1.0], line)
    assert res.warnings == w and res.to_dict()["warnings"] == w


@pytest.mark.slow
def test_cli_global_on_a_real_ifc_walk(tmp_path, capsys):
    ifc = DATA / "ifc" / "IfcOpenHouse_IFC4.ifc"
    if not ifc.exists():
        pytest.skip(f"{ifc} not found (shared data)")
    from bench.align_world import building_from_model
    from bimloc_addon.bim.model import load_model

    b = building_from_model(load_model(ifc), "IfcOpenHouse")
    walk, T, src, sensor = walk_and_frame(b, 7)
    write_cloud(tmp_path / "slam.ply", PointCloud(src))
    poses = np.array([make_pose(np.eye(3), p) for p in sensor])
    write_tum(tmp_path / "slam.txt", Trajectory(np.arange(len(poses), dtype=float), poses))
    rc = cli.main(["align", "--source", str(tmp_path / "slam.ply"), "--target", str(ifc), "--global",
                   "--trajectory", str(tmp_path / "slam.txt"), "--trajectory-out", str(tmp_path / "bim.txt"),
                   "--out", str(tmp_path / "T.json")])
    assert rc == 0
    data = json.loads((tmp_path / "T.json").read_text())
    assert data["method"] == "global4dof+icp" and not data["ambiguous"] and data["confidence"] > 0.05
    d, a = error(np.array(data["matrix"]), T, walk.points.mean(axis=0))
    assert d < 0.05 and a < 1.0
    assert len(data["hypotheses"]) >= 2 and np.allclose(data["hypotheses"][0]["matrix"], data["matrix"])
    assert "AMBIGUOUS" not in capsys.readouterr().out


@pytest.mark.slow
def test_scale_searched_for_monocular_slam():
    b = two_rooms(7.5)
    walk, T, src, sensor = walk_and_frame(b, 3)
    S = np.diag([1.25, 1.25, 1.25, 1.0])  # the SLAM map is 25% too large
    g = align_global.global_align(src @ S[:3, :3].T, global_map(b), sensor=sensor @ S[:3, :3].T,
                                  scales=(0.8, 1.0, 1.25))
    assert g.result.scale == pytest.approx(0.8, abs=1e-3)
    d, a = error(g.result.matrix @ S, T, walk.points.mean(axis=0))
    assert d < 0.05 and a < 1.0


def real_walk(name: str, seed: int, storey: int | None = None):
    """(model's GlobalMap, walk, T, source, sensor) for a raycast walk through a dev IFC, or skip."""
    ifc = DATA / "ifc" / f"{name}.ifc"
    if not ifc.exists():
        pytest.skip(f"{ifc} not found (shared data)")
    from bench.align_world import building_from_model
    from bimloc_addon.bim.model import load_model

    model = load_model(ifc)
    rng = np.random.default_rng(seed)
    walk = scan_walk(building_from_model(model, name), rng, storey=storey, step_m=1.0, az_step_deg=4.0,
                     el_step_deg=5.0, max_len_m=20.0)
    T = random_slam_frame(rng)
    return align_global.GlobalMap.from_model(model), walk, T, *moved(walk, T)


@pytest.mark.slow
def test_height_without_floor_or_ceiling_is_fixed_by_the_walls_edges():
    # SmallModelIfc2x3: four walls on a slab, no roof; the floor is missing from the cloud, so no surface
    # faces up or down on the BIM and ICP lets the furniture tops pull the walk onto the slab (40 cm low).
    gm, walk, T, src, sensor = real_walk("SmallModelIfc2x3", 5)
    res = align_global.global_align(src, gm, sensor=sensor).result
    errs = [error(np.array(h["matrix"]), T, walk.points.mean(axis=0)) for h in res.hypotheses]
    right = [k for k, (d, a) in enumerate(errs) if d < 0.05 and a < 1.0]
    assert right, f"the right alignment is among the hypotheses: {errs}"
    # the one room is symmetric under a half turn: the rival fits as well and the result says so
    half_turn = [k for k, (d, a) in enumerate(errs) if abs(a - 180.0) < 1.0]
    assert half_turn and res.ambiguous and "second-best" in res.ambiguity
    assert "up/down" not in res.ambiguity  # the walls' top and foot edges fix the height
    M = np.array(res.hypotheses[right[0]]["matrix"])
    assert abs((M @ T)[2, 3]) < 0.03


@pytest.mark.slow
def test_inside_a_solid_needs_the_normal_and_ray_parity():
    # duplex.ifc's party wall has mixed winding: by its faces' normals alone, points on the Level 2
    # ceiling lie 0.1-0.4 m inside it, which cost the true alignment its lead over the mirror flat.
    gm, walk, *_ = real_walk("duplex", 11, storey=2)
    pts = walk.points[::5]
    by_normal = np.mean(gm.depth_inside(pts) < -align_global.INSIDE_DEPTH_M)
    assert by_normal > 0.003
    assert np.mean(gm.inside(pts)) < 0.1 * by_normal
    for shift in ([0.3, 0, 0], [0, 0, -0.75]):  # into the walls, into the slab: still seen
        assert np.mean(gm.inside(pts + shift)) > 0.01


def test_height_search_recovers_an_icp_locked_off_in_height():
    # ICP can settle a few decimetres off in height (House's first storey: 27 cm up); the score's height
    # search from there finds the true height to its 2 cm step.
    b = two_rooms(7.5)
    gm = global_map(b)
    walk, T, src, sensor = walk_and_frame(b, 3)
    cf = align_global._features(src, sensor)
    pick = np.random.default_rng(0).choice(len(cf.points), 4000, replace=False)
    truth = np.linalg.inv(T)
    for dz in (0.27, -0.18):
        off = truth.copy()
        off[2, 3] += dz
        found, _ = align_global.fix_height(gm, off, cf.points[pick], cf.normals[pick], sensor, free=False)
        assert abs(found[2, 3] - truth[2, 3]) <= 0.021


def test_icp_held_level_keeps_the_cloud_level_and_finds_heading_and_position():
    from bimloc_addon.icp_level import icp_level, levelled, tilt_deg

    b = two_rooms(7.5)
    rng = np.random.default_rng(6)
    walk = scan_walk(b, rng, step_m=1.0, az_step_deg=4.0, el_step_deg=5.0, max_len_m=12.0)
    gm = global_map(b)
    off = make_pose(rotvec_to_matrix([0.0, 0.0, np.radians(4.0)]), [0.3, -0.2, 0.05])  # BIM -> cloud
    src = align.transform_points(off, walk.points)
    tilted = make_pose(rotvec_to_matrix([np.radians(2.0), 0.0, 0.0]), [0, 0, 0])
    r = icp_level(src, gm.levels, init=tilted)  # from a tilted start: levelled first
    assert tilt_deg(r.matrix) < 1e-9 and r.method == "icp4dof" and r.fitness > 0.8
    d, a = error(r.matrix, off, walk.points.mean(axis=0))
    assert d < 0.01 and a < 0.05, (d, a)
    # Levelling keeps the heading, the scale and where the pivot goes.
    T = 2.0 * np.eye(4)
    T[:3, :3] = 2.0 * rotvec_to_matrix([0.03, -0.02, 1.0])
    T[3, 3], T[:3, 3] = 1.0, [1.0, 2.0, 3.0]
    pivot = np.array([0.5, -1.0, 2.0])
    L = levelled(T, pivot)
    assert tilt_deg(L) < 1e-9 and np.isclose(np.linalg.det(L[:3, :3]), 8.0)
    assert np.allclose(align.transform_points(L, pivot[None]), align.transform_points(T, pivot[None]))
    assert np.isclose(np.arctan2(L[1, 0], L[0, 0]), np.arctan2(T[1, 0], T[0, 0]))
