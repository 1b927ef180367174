"""LiDAR localization in the BIM map on simulated VLP-16 sequences from the AS-BUILT world (one column
moved 0.7 m, a crate of clutter): accuracy, deviations, a gap, degeneracy, deskewing, global init, CLI."""

import json

import numpy as np
import pytest

from bimloc_addon.formats.trajectory import Trajectory, read_tum, write_tum
from bimloc_addon.lidar.map import ElementInfo, map_from_mesh, read_map, write_map
from bimloc_addon.lidar.pipeline import localize
from bimloc_addon.lidar.scans import write_scan_folder
from bimloc_addon.lidar.simulate import (
    MOVED_COLUMN,
    MOVED_OFFSET,
    box_corridor,
    corridor_walk,
    simulate_sequence,
)
from bimloc_addon.lidar.tracker import LOST, RECOVERED, TrackerConfig, track
from bimloc_addon.metrics import evaluate
from bimloc_addon.render.raycast import MeshScene
from bimloc_addon.transforms import make_pose, rotvec_to_matrix

N_SCANS = 60  # 6 s at 10 Hz, 6 m of corridor past the moved column (x = 6 m) and the crate (x = 10 m)


def planned_map(density=50.0):
    v, f, fe, elements = box_corridor(as_built=False)
    info = {i: ElementInfo(i, guid, cls, "Ground floor", name) for i, (name, cls, guid) in elements.items()}
    return map_from_mesh(v, f, fe, info, density, source="planned box corridor")


@pytest.fixture(scope="module")
def world():
    v, f, fe, elements = box_corridor(as_built=True)
    return MeshScene(v, f, fe)


@pytest.fixture(scope="module")
def sequence(world):
    ts, gt = corridor_walk(N_SCANS, speed_m_s=1.2, start_x=2.0)
    return ts, gt, simulate_sequence(world, ts, gt, seed=1)


@pytest.fixture(scope="module")
def localized(sequence):
    ts, gt, scans = sequence
    T0 = gt[0] @ make_pose(rotvec_to_matrix([0.0, 0.0, np.deg2rad(3.0)]), [0.15, -0.1, 0.05])  # rough init
    bim_map = planned_map()
    return localize(bim_map, scans, init_pose=T0)


def test_accuracy_on_the_as_built_sequence(sequence, localized):
    ts, gt, _ = sequence
    res = localized
    assert [r.state for r in res.reports] == ["tracking"] * N_SCANS
    ev = evaluate(Trajectory(ts, gt), res.trajectory)
    # VLP-16 range noise 3 cm over ~1000 constraining points: millimetres; goal 3 cm / 0.3 deg
    assert ev["ate_trans_m"]["rmse"] < 0.03
    assert ev["ate_rot_deg"]["rmse"] < 0.3
    # no jump where the deviation is: the error changes by far less than 0.1 m from scan to scan
    err = res.trajectory.positions - gt[:, :3, 3]
    assert np.max(np.linalg.norm(np.diff(err, axis=0), axis=1)) < 0.05
    for r in res.reports:
        assert r.fitness > 0.6 and r.rmse_m < 0.05


def test_the_moved_column_and_the_clutter_are_found(localized):
    dev = localized.deviations
    assert [e["name"] for e in dev["elements"]] == [MOVED_COLUMN]
    col = dev["elements"][0]
    assert col["guid"].startswith("BOXCORRIDOR") and col["ifc_class"] == "IfcColumn"
    assert col["offset_m"] == pytest.approx(0.7, abs=0.05)
    assert np.allclose(col["offset"], MOVED_OFFSET, atol=0.05)
    assert col["n_scans"] >= N_SCANS // 2
    crate = [c for c in dev["not_in_bim"]
             if np.linalg.norm(np.subtract(c["centroid"][:2], (10.4, 0.5))) < 0.4]
    assert len(crate) == 1 and crate[0]["n_scans"] >= N_SCANS // 2
    assert len(dev["not_in_bim"]) == 1  # nothing else is reported as not in the BIM


def test_a_two_second_gap_is_reported_as_a_loss_and_recovered(world):
    ts, gt = corridor_walk(80, speed_m_s=1.0, start_x=2.0)
    keep = np.r_[0:25, 45:80]  # scans 25..44 missing: 2 s without data
    scans = simulate_sequence(world, ts[keep], gt[keep], seed=2)
    res = localize(planned_map(), scans, init_pose=gt[0], deviations=False)
    after = res.reports[25]  # searched; its candidates are verified on the next scans before one is reported
    assert after.gap_s == pytest.approx(2.1) and after.state == LOST and after.recovery == "search"
    losses = res.losses()
    assert len(losses) == 1 and losses[0]["gap_s"] == pytest.approx(2.1)
    assert 25 < losses[0]["recovered_at"] < 25 + 5
    assert res.reports[losses[0]["recovered_at"]].state == RECOVERED
    assert all(r.state != LOST for r in res.reports[losses[0]["recovered_at"]:])
    ev = evaluate(Trajectory(ts[keep], gt[keep]), res.trajectory)
    assert ev["ate_trans_m"]["max"] < 0.05


def test_a_scan_far_from_the_prediction_is_lost_not_jumped(world):
    """A scan from somewhere else entirely (beyond the search radius) is reported lost and left out."""
    ts, gt = corridor_walk(12, start_x=2.0)
    gt = gt.copy()
    gt[8, :3, 3] = (2.0, -1.5, 1.2)  # inside a room, 2.5 m from the corridor path
    gt[8, :3, :3] = rotvec_to_matrix([0, 0, 2.0])
    scans = simulate_sequence(world, ts, gt, seed=3)
    cfg = TrackerConfig(max_speed_m_s=0.0, recovery_min_radius_m=0.5)
    bim_map = planned_map()
    reports, stamps, poses = track(bim_map, scans, gt[0], cfg)
    assert reports[8].state == LOST  # the room next door looks like the corridor: not a jump into it
    assert len(poses) == 11 and reports[9].state != LOST
    assert np.max(np.linalg.norm(poses[:, :3, 3] - np.delete(gt, 8, axis=0)[:, :3, 3], axis=1)) < 0.03


def test_degenerate_corridor_is_detected_and_the_prediction_kept():
    """A plain 300 m corridor: no feature along x within the VLP-16's 100 m range. Along x the pose is
    the prediction's: without a prior the sensor seems to stand still (motion along a featureless
    corridor is unobservable); an odometry prior carries it."""
    from bimloc_addon.meshes import box_mesh as _box

    parts = [_box((-150, -0.2, -0.2), (150, 2.2, 0)), _box((-150, -0.2, 3.0), (150, 2.2, 3.2)),
             _box((-150, -0.2, 0), (150, 0, 3)), _box((-150, 2.0, 0), (150, 2.2, 3))]
    v = np.vstack([p[0] for p in parts])
    f = np.vstack([p[1] + 8 * k for k, p in enumerate(parts)])
    fe = np.repeat(np.arange(4), 12)
    bim_map = map_from_mesh(v, f, fe, density_pts_m2=20.0)
    ts, gt = corridor_walk(15, speed_m_s=1.0, start_x=0.0)
    scans = simulate_sequence(MeshScene(v, f, fe), ts, gt, seed=4)
    reports, stamps, poses = track(bim_map, scans, gt[0])
    assert all("tx" in r.degenerate for r in reports)
    assert all(r.condition < 1e-3 for r in reports)
    # reported as such: not tracking, the along-corridor direction from the prediction, its sigma growing
    assert all(r.state == "degraded" and "tx" in r.constrained_by["prediction"] for r in reports)
    assert all("ty" in r.constrained_by["map"] for r in reports)
    assert reports[-1].sigma_m > reports[1].sigma_m
    err = poses[:, :3, 3] - gt[:, :3, 3]
    assert np.max(np.abs(err[:, 1:])) < 0.03  # across the corridor: constrained
    # along it: the motion is the scan-to-scan odometry's guess, which leaks a little of the two scans'
    # ring artefacts (0.056 m over these 1.4 m, measured; the sensor moved 1.4 m, the map says nothing)
    assert np.ptp(poses[:, 0, 3]) < 0.1
    odometry = Trajectory(ts, gt @ make_pose(np.eye(3), [0.0, 0.0, 0.0]))
    reports, stamps, poses = track(bim_map, scans, gt[0], odometry=odometry)
    assert np.max(np.linalg.norm(poses[:, :3, 3] - gt[:, :3, 3], axis=1)) < 0.03


def test_deskewing_with_per_point_times(world):
    """A fast sweep (2 m/s, turning 45 deg/s): points carry firing times; deskewing removes the skew
    (about 0.1 m and 4 deg without it, a sweep's motion) once the velocity is known."""
    ts = np.arange(20) / 10.0
    gt = np.array([make_pose(rotvec_to_matrix([0, 0, np.deg2rad(45.0) * t]), [2.0 + 2.0 * t, 1.0, 1.2])
                   for t in ts])
    scans = simulate_sequence(world, ts, gt, seed=5, motion=True)
    bim_map = planned_map()
    errs = {}
    for deskew in (True, False):
        reports, stamps, poses = track(bim_map, scans, gt[0], TrackerConfig(deskew=deskew))
        late = stamps > 0.45  # after the first scans, which have no velocity to deskew with
        e = poses[late, :3, 3] - gt[np.searchsorted(ts, stamps[late]), :3, 3]
        errs[deskew] = float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))
    assert errs[True] < 0.03
    assert errs[True] < 0.4 * errs[False]


def test_global_initialisation_of_the_first_scan(sequence):
    from bimloc_addon.lidar.initial_pose import initial_pose_global

    ts, gt, scans = sequence
    T = initial_pose_global(planned_map(), scans[0])
    assert np.linalg.norm(T[:3, 3] - gt[0, :3, 3]) < 0.05


def test_storey_map_is_chosen_by_height():
    v, f, fe, elements = box_corridor(as_built=False)
    v2 = np.vstack([v, v + [0, 0, 3.2]])
    f2 = np.vstack([f, f + len(v)])
    fe2 = np.concatenate([fe, fe + 100])
    info = {i: ElementInfo(i, g, c, "Ground floor", n) for i, (n, c, g) in elements.items()}
    info |= {i + 100: ElementInfo(i + 100, g + "U", c, "First floor", n) for i, (n, c, g) in elements.items()}
    bim_map = map_from_mesh(v2, f2, fe2, info, 30.0)
    assert bim_map.storey_at(1.2) == "Ground floor" and bim_map.storey_at(4.4) == "First floor"
    pts, _, el, _ = bim_map.submap("First floor")
    assert pts[:, 2].min() > 2.3 and np.all(el[pts[:, 2] > 3.3] >= 100)
    ts, gt = corridor_walk(8, start_x=2.0)
    gt[:, 2, 3] += 3.2
    scans = simulate_sequence(MeshScene(v2, f2, fe2), ts, gt, seed=6)
    reports, stamps, poses = track(bim_map, scans, gt[0])
    assert all(r.storey == "First floor" for r in reports)
    assert np.max(np.linalg.norm(poses[:, :3, 3] - gt[:, :3, 3], axis=1)) < 0.03


def test_cli_writes_trajectory_report_deviations_and_bcf(tmp_path, sequence):
    import zipfile

    from bimloc_addon.cli import main
    from bimloc_addon.lidar.bcf import read_bcf_topics

    ts, gt, scans = sequence
    write_map(tmp_path / "map.ply", planned_map())
    assert read_map(tmp_path / "map.ply").mesh is not None
    write_scan_folder(tmp_path / "scans", scans[:30])
    write_tum(tmp_path / "init.txt", Trajectory(ts[:1], gt[:1]))
    rc = main(["localize-lidar", "--map", str(tmp_path / "map.ply"), "--scans", str(tmp_path / "scans"),
               "--init", str(tmp_path / "init.txt"), "--out", str(tmp_path / "traj.txt"),
               "--report", str(tmp_path / "report.json"), "--deviations", str(tmp_path / "dev.json"),
               "--bcf", str(tmp_path / "dev.bcfzip")])
    assert rc == 0
    traj = read_tum(tmp_path / "traj.txt")
    assert len(traj) == 30 and np.max(np.linalg.norm(traj.positions - gt[:30, :3, 3], axis=1)) < 0.03
    report = json.loads((tmp_path / "report.json").read_text())
    assert len(report["scans"]) == 30
    assert {"fitness", "rmse_m", "time_ms", "state"} <= set(report["scans"][0])
    dev = json.loads((tmp_path / "dev.json").read_text())
    assert [e["name"] for e in dev["elements"]] == [MOVED_COLUMN]
    with zipfile.ZipFile(tmp_path / "dev.bcfzip") as z:
        names = z.namelist()
        assert "bcf.version" in names and b'VersionId="2.1"' in z.read("bcf.version")
    topics = read_bcf_topics(tmp_path / "dev.bcfzip")
    assert len(topics) == 1 and topics[0]["selected"] == [dev["elements"][0]["guid"]]
    assert topics[0]["has_snapshot"]


def test_cli_errors_are_one_line(tmp_path, capsys):
    from bimloc_addon.cli import main

    write_map(tmp_path / "map.ply", planned_map(10.0))
    (tmp_path / "scans").mkdir()
    (tmp_path / "scans" / "000000.bin").write_bytes(b"\0" * 30)
    (tmp_path / "init.txt").write_text("0 0 0 0 0 0 0 1\n")
    rc = main(["localize-lidar", "--map", str(tmp_path / "map.ply"), "--scans", str(tmp_path / "scans"),
               "--rate", "10", "--init", str(tmp_path / "init.txt"), "--out", str(tmp_path / "t.txt")])
    assert rc == 1
    assert "000000.bin" in capsys.readouterr().err


def test_initial_pose_from_point_pairs(tmp_path, sequence):
    """Four picked scan points (sensor frame) and their BIM positions give the first pose (Umeyama)."""
    from bimloc_addon.align import write_pairs
    from bimloc_addon.transforms import apply

    ts, gt, scans = sequence
    picks = scans[0].points[[10, 5000, 12000, 20000]]
    write_pairs(tmp_path / "pairs.json", picks, apply(gt[0], picks) + 0.01)  # 1 cm picking error
    res = localize(planned_map(), scans[:5], pairs_path=tmp_path / "pairs.json", deviations=False)
    assert res.init_method == "pairs"
    assert np.max(np.linalg.norm(res.trajectory.positions - gt[:5, :3, 3], axis=1)) < 0.03


def test_cli_localizes_a_ros2_bag(tmp_path, sequence):
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    from bimloc_addon.cli import main

    ts, gt, scans = sequence
    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1)
              for k, n in enumerate("xyz")]
    with Writer(tmp_path / "bag", version=9) as w:
        conn = w.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=store)
        for t, scan in zip(ts[:8], scans[:8], strict=True):
            ns = int(round((100.0 + t) * 1e9))
            data = np.frombuffer(scan.points.astype("<f4").tobytes(), np.uint8)
            msg = T["sensor_msgs/msg/PointCloud2"](
                header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9,
                                                                                         nanosec=ns % 10**9),
                                                frame_id="velodyne"),
                height=1, width=len(scan), fields=fields, is_bigendian=False, point_step=12,
                row_step=12 * len(scan), data=data, is_dense=True)
            w.write(conn, ns, store.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
    write_map(tmp_path / "map.ply", planned_map(30.0))
    write_tum(tmp_path / "init.txt", Trajectory(ts[:1] + 100.0, gt[:1]))
    assert main(["localize-lidar", "--map", str(tmp_path / "map.ply"), "--bag", str(tmp_path / "bag"),
                 "--topic", "/velodyne_points", "--init", str(tmp_path / "init.txt"),
                 "--out", str(tmp_path / "traj.txt")]) == 0
    traj = read_tum(tmp_path / "traj.txt")
    assert np.allclose(traj.timestamps, ts[:8] + 100.0, atol=1e-6)
    assert np.max(np.linalg.norm(traj.positions - gt[:8, :3, 3], axis=1)) < 0.03
