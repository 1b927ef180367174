"""Point pairs (Umeyama), point-to-plane ICP and global registration on a BIM-like synthetic room."""

import json

import numpy as np
import pytest

from bimloc_addon import align, cli
from bimloc_addon.errors import GeometryError, InputError
from bimloc_addon.formats.clouds import PointCloud, read_cloud, write_cloud
from bimloc_addon.formats.trajectory import Trajectory, read_tum, write_tum
from bimloc_addon.meshes import box_mesh as box
from bimloc_addon.transforms import axis_rotation, make_pose, nearest_rotation, rotation_angle

RNG = np.random.default_rng(21)


def room_scene():
    """An 8 x 5 x 3 m room with a pillar, a cabinet and a beam: a map with normals."""
    parts = [box((0, 0, 0), (8, 5, 3)), box((2.0, 1.0, 0), (2.4, 1.4, 3)), box((6.0, 3.5, 0), (7.5, 5, 1.2)),
             box((0, 2.2, 2.6), (8, 2.6, 3))]
    verts, faces, n = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + n)
        n += len(v)
    return align.sample_mesh(np.vstack(verts), np.vstack(faces), spacing_m=0.05, seed=1)


@pytest.fixture(scope="module")
def scene():
    return room_scene()


def random_similarity(scale=1.0):
    S = make_pose(nearest_rotation(RNG.normal(size=(3, 3))), RNG.uniform(-10, 10, 3))
    S[:3, :3] *= scale
    return S


@pytest.mark.parametrize("with_scale", [False, True])
def test_pairs_recover_known_similarity(with_scale):
    S = random_similarity(1.7 if with_scale else 1.0)
    src = RNG.uniform(-5, 5, (6, 3))
    res = align.solve_pairs(src, align.transform_points(S, src), with_scale=with_scale)
    assert np.abs(res.matrix - S).max() < 1e-9
    assert max(res.residuals_m) < 1e-9 and res.method == "pairs"
    assert res.scale == pytest.approx(1.7 if with_scale else 1.0, abs=1e-12)


def test_pairs_residuals_show_a_bad_pick():
    S = random_similarity()
    src = RNG.uniform(-5, 5, (5, 3))
    dst = align.transform_points(S, src)
    dst[3] += [0.3, 0, 0]
    res = align.solve_pairs(src, dst)
    assert int(np.argmax(res.residuals_m)) == 3


@pytest.mark.parametrize("pts,match", [
    ([[0, 0, 0], [1, 0, 0]], "at least 3"),
    ([[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3.0000001]], "collinear"),
    ([[0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 1, 0]], "picks 2 and 3 coincide"),
])
def test_degenerate_picks_refused(pts, match):
    pts = np.array(pts, dtype=float)
    with pytest.raises(GeometryError, match=match):
        align.solve_pairs(pts, pts + 1.0)


def test_icp_from_half_metre_five_degrees(scene):
    pts, nrm = scene
    T_true = make_pose(axis_rotation("z", np.radians(5.0)) @ axis_rotation("x", np.radians(1.0)),
                       [0.35, -0.3, 0.15])  # 0.49 m, ~5.1 degrees
    source = align.transform_points(np.linalg.inv(T_true), pts[RNG.choice(len(pts), 20000, replace=False)])
    source += RNG.normal(scale=0.005, size=source.shape)
    res = align.icp(source, pts, nrm)
    err = np.linalg.inv(T_true) @ res.matrix
    assert np.linalg.norm(err[:3, 3]) < 0.01
    assert np.degrees(rotation_angle(err[:3, :3])) < 0.1
    assert res.fitness > 0.9 and res.rmse_m < 0.03  # point-to-point, bounded by the 4 cm voxels


def test_global_registration_then_icp(scene):
    pts, nrm = scene
    T_true = make_pose(axis_rotation("z", np.radians(70.0)), [3.0, -2.0, 0.5])
    source = align.transform_points(np.linalg.inv(T_true), pts[RNG.choice(len(pts), 30000, replace=False)])
    glob = align.global_registration(source, pts, voxel_m=0.15, seed=0, target_normals=nrm)
    bim_map = align.MapLevels(pts, nrm)
    res = align.icp(source, bim_map, init=glob.matrix)
    err = np.linalg.inv(T_true) @ res.matrix
    assert np.linalg.norm(err[:3, 3]) < 0.01 and np.degrees(rotation_angle(err[:3, :3])) < 0.1
    again = align.icp(source, bim_map, init=glob.matrix)  # the map's levels are reused, same answer
    assert np.abs(again.matrix - res.matrix).max() < 1e-9


def test_pairs_files_and_cli(tmp_path, scene):
    pts, nrm = scene
    S = make_pose(axis_rotation("z", 0.4), [1.0, 2.0, 0.0])
    S[:3, :3] *= 0.5  # a SLAM cloud at twice the BIM's scale
    Si = np.linalg.inv(S)
    cloud = PointCloud(align.transform_points(Si, pts[::4]))
    write_cloud(tmp_path / "slam.ply", cloud)
    write_cloud(tmp_path / "map.ply", PointCloud(pts, normals=nrm))
    picks_bim = np.array([[0, 0, 0], [8, 0, 3], [8, 5, 0], [2.0, 1.0, 3.0], [0, 5, 3.0]])
    picks_src = align.transform_points(Si, picks_bim) + RNG.normal(scale=0.004, size=(5, 3))
    align.write_pairs(tmp_path / "pairs.json", picks_src, picks_bim)
    ts = np.arange(5.0)
    traj = Trajectory(ts, np.array([make_pose(np.eye(3), p) for p in align.transform_points(Si, picks_bim)]))
    write_tum(tmp_path / "slam.txt", traj)
    rc = cli.main(["align", "--source", str(tmp_path / "slam.ply"), "--target", str(tmp_path / "map.ply"),
                   "--pairs", str(tmp_path / "pairs.json"), "--scale", "--icp", "--voxels", "0.1,0.04",
                   "--trajectory", str(tmp_path / "slam.txt"), "--trajectory-out", str(tmp_path / "bim.txt"),
                   "--cloud-out", str(tmp_path / "aligned.ply"), "--out", str(tmp_path / "T.json")])
    assert rc == 0
    data = json.loads((tmp_path / "T.json").read_text())
    assert set(data) == {"matrix", "scale", "rmse_m", "fitness", "method", "residuals_m"}
    assert data["method"] == "pairs+icp" and len(data["residuals_m"]) == 5
    M = np.array(data["matrix"])
    assert data["scale"] == pytest.approx(0.5, rel=2e-3)
    assert np.abs(align.transform_points(M, picks_src) - picks_bim).max() < 0.02
    assert np.abs(read_tum(tmp_path / "bim.txt").positions - picks_bim).max() < 0.02
    assert np.abs(read_cloud(tmp_path / "aligned.ply").points[:100] - pts[::4][:100]).max() < 0.02
    assert align.read_transform(tmp_path / "T.json").method == "pairs+icp"


def test_bad_pairs_files(tmp_path):
    p = tmp_path / "pairs.json"
    for text, match in [("{", "pairs.json:1: not valid JSON"), ('{"p": []}', "expected"),
                        ('{"pairs": [{"source": [1, 2]}]}', "pair 1"),
                        ('{"pairs": [{"source": [1, 2, 3], "target": [1, 2]}]}', "pair 1")]:
        p.write_text(text)
        with pytest.raises(InputError, match=match):
            align.read_pairs(p)
    assert cli.main(["align", "--source", str(p), "--target", str(p), "--out", str(tmp_path / "o.json")]) == 1
