"""ATE/RPE agree with evo 1.38.1 (its Python API and the figures its CLI printed, shared/data/README.md)."""

import json

import numpy as np
import pytest

from bimloc_addon import cli
from bimloc_addon.errors import InputError
from bimloc_addon.formats.trajectory import Trajectory, read_kitti, read_tum, write_euroc, write_tum
from bimloc_addon.metrics import associate, evaluate, statistics
from bimloc_addon.transforms import axis_rotation, make_pose

# (ref, est, options, key, evo figures rmse, mean, median, std, min, max) from shared/data/README.md
README = [
    ("KITTI_00_gt.txt", "KITTI_00_ORB.txt", dict(align="se3"), "ate_trans_m",
     (1.303450, 1.156997, 1.065625, 0.600282, 0.069313, 3.587949)),
    ("KITTI_00_gt.txt", "KITTI_00_ORB.txt", dict(delta=10, delta_unit="m"), "rpe_trans_m",
     (0.236763, 0.172301, 0.138488, 0.162386, 0.025323, 1.331392)),
    ("KITTI_00_gt.txt", "KITTI_00_ORB.txt", dict(), "rpe_trans_m",
     (0.028120, 0.019301, 0.014709, 0.020450, 0.000312, 0.302712)),
    ("KITTI_00_gt.txt", "KITTI_00_ORB.txt", dict(align="se3"), "ate_rot_deg",
     (0.756301, 0.616516, 0.527891, 0.438062, 0.112820, 6.752584)),
    ("KITTI_00_gt.txt", "KITTI_00_ORB.txt", dict(), "rpe_rot_deg",
     (0.114974, 0.059583, 0.041074, 0.098330, 0.002244, 2.196615)),
    ("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-ORB_kf_mono.txt", dict(align="sim3"), "ate_trans_m",
     (0.009755, 0.008219, 0.007909, 0.005254, 0.001877, 0.027924)),
    ("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-rgbdslam.txt", dict(), "ate_trans_m",
     (0.020079, 0.018063, 0.016518, 0.008771, 0.001256, 0.043289)),
    ("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-rgbdslam.txt", dict(align="se3"), "ate_trans_m",
     (0.013470, 0.012024, 0.011183, 0.006071, 0.000955, 0.034760)),
    ("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-rgbdslam.txt", dict(), "rpe_trans_m",
     (0.005764, 0.004816, 0.004139, 0.003168, 0.000171, 0.020866)),
    ("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-rgbdslam.txt", dict(), "rpe_rot_deg",
     (0.353613, 0.300307, 0.262139, 0.186704, 0.016937, 1.633296)),
    ("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-rgbdslam_drift.txt", dict(align="se3"), "ate_trans_m",
     (0.013470, 0.012025, 0.011183, 0.006071, 0.000956, 0.034760)),
    ("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-rgbdslam.txt", dict(align="se3"), "ate_rot_deg",
     (2.057700, 2.024695, 2.000841, 0.367064, 0.741958, 3.639591)),
]


def _read(path):
    return read_kitti(path) if "KITTI" in path.name else read_tum(path)


@pytest.mark.parametrize("ref,est,opts,key,figures", README, ids=[f"{r[1]}-{r[3]}-{r[2]}" for r in README])
def test_matches_evo_readme_figures(shared_data, ref, est, opts, key, figures):
    d = shared_data / "trajectories"
    res = evaluate(_read(d / ref), _read(d / est), by_index="KITTI" in ref, **opts)
    got = [res[key][k] for k in ("rmse", "mean", "median", "std", "min", "max")]
    assert np.allclose(got, figures, atol=6e-7), (got, figures)  # README rounds to 6 decimals


def _evo_figures(ref_path, est_path, kind, align, delta, unit, rot):
    from evo.core import metrics, sync
    from evo.tools import file_interface as fi

    if kind == "kitti":
        ref, est = fi.read_kitti_poses_file(str(ref_path)), fi.read_kitti_poses_file(str(est_path))
    else:
        reader = fi.read_euroc_csv_trajectory if kind == "euroc" else fi.read_tum_trajectory_file
        ref, est = reader(str(ref_path)), fi.read_tum_trajectory_file(str(est_path))
        ref, est = sync.associate_trajectories(ref, est, max_diff=0.01)
    if align != "none":
        est.align(ref, correct_scale=(align == "sim3"))
    rel = metrics.PoseRelation.rotation_angle_deg if rot else metrics.PoseRelation.translation_part
    out = {}
    ape = metrics.APE(rel)
    ape.process_data((ref, est))
    out["ate"] = ape.get_all_statistics()
    evo_unit = metrics.Unit.meters if unit == "m" else metrics.Unit.frames
    rpe = metrics.RPE(rel, delta=delta, delta_unit=evo_unit, all_pairs=False)
    rpe.process_data((ref, est))
    out["rpe"] = rpe.get_all_statistics()
    return out


def _compare(res, evo, rot):
    for name in ("ate", "rpe"):
        key = f"{name}_rot_deg" if rot else f"{name}_trans_m"
        for k in ("max", "mean", "median", "rmse", "std", "min"):
            assert res[key][k] == pytest.approx(evo[name][k], abs=1e-6), (key, k)


@pytest.mark.parametrize("align", ["none", "se3", "sim3"])
@pytest.mark.parametrize("delta,unit", [(1, "frames"), (5, "frames"), (0.2, "m")])
def test_matches_evo_api_tum(shared_data, align, delta, unit):
    d = shared_data / "trajectories"
    ref, est = d / "freiburg1_xyz-groundtruth.txt", d / "freiburg1_xyz-ORB_kf_mono.txt"
    res = evaluate(read_tum(ref), read_tum(est), align=align, delta=delta, delta_unit=unit)
    for rot in (False, True):
        _compare(res, _evo_figures(ref, est, "tum", align, delta, unit, rot), rot)


def test_matches_evo_api_kitti_sim3(shared_data):
    d = shared_data / "trajectories"
    ref, est = d / "KITTI_00_gt.txt", d / "KITTI_00_ORB.txt"
    res = evaluate(read_kitti(ref), read_kitti(est), align="sim3", delta=50, delta_unit="m", by_index=True)
    for rot in (False, True):
        _compare(res, _evo_figures(ref, est, "kitti", "sim3", 50, "m", rot), rot)


def _synthetic_pair(n=200):
    rng = np.random.default_rng(11)
    ts = np.arange(n) * 0.05 + 1000.0
    poses = []
    for k, t in enumerate(ts):
        R = axis_rotation("z", 0.02 * k) @ axis_rotation("x", 0.1 * np.sin(t))
        poses.append(make_pose(R, [np.cos(0.03 * k) * 3, np.sin(0.03 * k) * 2, 0.1 * k]))
    ref = Trajectory(ts, np.array(poses))
    S = make_pose(axis_rotation("z", 0.7), [2, -1, 0.5])
    S[:3, :3] *= 0.4
    est = ref.transformed(world=np.linalg.inv(S))
    est.poses[:, :3, 3] += rng.normal(scale=0.01, size=(n, 3))
    est.timestamps = ts + rng.uniform(-0.004, 0.004, n)
    return ref, est, S


def test_euroc_reference_cli_matches_evo(tmp_path):
    ref, est, _ = _synthetic_pair()
    write_euroc(tmp_path / "gt.csv", ref)
    write_tum(tmp_path / "est.txt", est)
    out = tmp_path / "result.json"
    rc = cli.main(["evaluate", "--ref", str(tmp_path / "gt.csv"), "--est", str(tmp_path / "est.txt"),
                   "--format", "euroc", "--align", "sim3", "--delta", "0.5", "--delta-unit", "m",
                   "--out", str(out)])
    assert rc == 0
    res = json.loads(out.read_text())
    for key in ("ate_trans_m", "ate_rot_deg", "rpe_trans_m", "rpe_rot_deg"):
        assert set(res[key]) == {"max", "mean", "median", "rmse", "std", "min"}
    assert res["pairs"] == 200 and np.array(res["align"]["matrix"]).shape == (4, 4)
    assert res["align"]["scale"] == pytest.approx(0.4, rel=0.01)
    for rot in (False, True):
        _compare(res, _evo_figures(tmp_path / "gt.csv", tmp_path / "est.txt", "euroc", "sim3", 0.5, "m", rot),
                 rot)


def test_sim3_recovers_scale_and_noise_level():
    ref, est, S = _synthetic_pair()
    res = evaluate(ref, est, align="sim3")
    assert np.abs(np.array(res["align"]["matrix"]) - S).max() < 0.01
    # 1 cm noise per axis on the estimate, scaled by 0.4 onto the reference: rmse ~ sqrt(3) * 0.004 m
    assert res["ate_trans_m"]["rmse"] == pytest.approx(np.sqrt(3) * 0.01 * 0.4, rel=0.15)
    assert res["ate_rot_deg"]["max"] < 0.05  # only the alignment rotation error from position noise


def test_association_follows_evo():
    from evo.core.sync import matching_time_indices

    ref = np.array([0.0, 1.0, 2.0, 3.0])
    est = np.array([0.005, 1.02, 1.995, 2.0049, 4.0])
    i, j = associate(ref, est)
    assert i.tolist() == [0, 2] and j.tolist() == [0, 3]  # nearest within 0.01 s; 1.0 and 3.0 unmatched
    rng = np.random.default_rng(2)
    for _ in range(20):
        a = np.sort(rng.uniform(0, 5, 60))
        b = np.sort(rng.uniform(0, 5, 80))
        i, j = associate(a, b, 0.02)
        ia, jb = matching_time_indices(a, b, 0.02)
        assert i.tolist() == ia and j.tolist() == jb


def test_errors():
    ref, est, _ = _synthetic_pair(10)
    est.timestamps = est.timestamps + 100.0
    with pytest.raises(InputError, match="no matching timestamps"):
        evaluate(ref, est)
    with pytest.raises(InputError, match="equally long"):
        evaluate(ref, Trajectory(ref.timestamps[:5], ref.poses[:5]), by_index=True)
    with pytest.raises(InputError, match="align must be"):
        evaluate(ref, ref, align="sim2")
    assert np.isnan(statistics([])["rmse"])


def _with_repeats(traj, every, shift=0.0):
    """Every ``every``-th row repeated at the same stamp with a pose moved by ``shift`` m (as the
    ground truths of TUM fr2/desk and EuRoC V1_02 repeat stamps)."""
    ts, poses = [], []
    for k, (t, T) in enumerate(zip(traj.timestamps, traj.poses, strict=True)):
        ts.append(t)
        poses.append(T)
        if k % every == 3:
            T2 = T.copy()
            T2[:3, 3] += shift
            ts.append(t)
            poses.append(T2)
    return Trajectory(np.array(ts), np.array(poses))


@pytest.mark.parametrize("kind,align,delta,unit", [("tum", "none", 1, "frames"), ("tum", "sim3", 0.5, "m"),
                                                   ("euroc", "se3", 5, "frames"), ("tum-unsorted", "se3", 1,
                                                                                   "frames")])
def test_repeated_stamps_match_evo(tmp_path, kind, align, delta, unit):
    ref, est, _ = _synthetic_pair()
    ref, est = _with_repeats(ref, 17, 0.03), _with_repeats(est, 23, -0.02)
    if kind == "tum-unsorted":  # two estimate rows swapped: evo matches by linear search
        est.timestamps[[40, 41]] = est.timestamps[[41, 40]]
        est.poses[[40, 41]] = est.poses[[41, 40]]
    ref_path = tmp_path / ("gt.csv" if kind == "euroc" else "gt.txt")
    (write_euroc if kind == "euroc" else write_tum)(ref_path, ref)
    write_tum(tmp_path / "est.txt", est)
    out = tmp_path / "RESULT.json"
    argv = ["evaluate", "--ref", str(ref_path), "--est", str(tmp_path / "est.txt"), "--align", align,
            "--delta", str(delta), "--delta-unit", unit, "--out", str(out)]
    assert cli.main(argv + ["--format", "euroc" if kind == "euroc" else "tum"]) == 0
    res = json.loads(out.read_text())
    assert res["timestamps"]["ref"]["repeated"] == 12 and res["timestamps"]["est"]["repeated"] == 9
    assert res["timestamps"]["dropped"] == 0
    assert res["timestamps"]["est"]["decreasing"] == (1 if kind == "tum-unsorted" else 0)
    for rot in (False, True):
        evo_kind = "euroc" if kind == "euroc" else "tum"
        _compare(res, _evo_figures(ref_path, tmp_path / "est.txt", evo_kind, align, delta, unit, rot), rot)
