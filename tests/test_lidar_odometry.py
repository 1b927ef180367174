"""Scan-to-scan odometry (lidar/odometry.py), the verification of recovery candidates (lidar/recovery.py
``Verifier``) and the deviation test for a wall moved by less than its thickness (lidar/deviations.py),
on simulated VLP-16 scans of the box corridor and on hand-made points."""

import numpy as np
import pytest

from bimloc_addon.lidar.deviations import DeviationCollector
from bimloc_addon.lidar.icp import IcpResult
from bimloc_addon.lidar.map import ElementInfo, map_from_mesh
from bimloc_addon.lidar.odometry import ScanOdometry
from bimloc_addon.lidar.recovery import Verifier, VerifyConfig
from bimloc_addon.lidar.simulate import box_corridor, simulate_sequence
from bimloc_addon.lidar.tracker import subsample
from bimloc_addon.meshes import box_mesh
from bimloc_addon.render.raycast import MeshScene
from bimloc_addon.transforms import invert, make_pose, matrix_to_rotvec, rotvec_to_matrix


@pytest.fixture(scope="module")
def world():
    v, f, fe, _ = box_corridor(as_built=True)
    return MeshScene(v, f, fe)


def test_odometry_follows_a_turn_on_the_spot(world):
    """Turning on the spot at 75 deg/s (7.5 deg between 10 Hz scans) from a zero-motion guess: the
    constant-velocity prediction is 7.5 deg off at the turn's start (where the map ICP of AC20-FZK-Haus
    fell 3-9 deg behind); the odometry's step is within 0.3 deg and 1 cm of the truth."""
    ts = np.arange(6) / 10.0
    gt = np.array([make_pose(rotvec_to_matrix([0, 0, np.deg2rad(-75.0) * t]), [4.0, 1.0, 1.2]) for t in ts])
    scans = simulate_sequence(world, ts, gt, seed=3)
    odo, rng = ScanOdometry(), np.random.default_rng(0)
    steps = []
    for k, s in enumerate(scans):
        pts = s.points[subsample(s.points, 0.3, 1500, rng)]
        D, res = odo.step(pts, np.eye(4), s.points)
        assert (D is None) == (k == 0)
        if D is not None:
            E = invert(invert(gt[k - 1]) @ gt[k]) @ D
            steps.append((np.degrees(np.linalg.norm(matrix_to_rotvec(E[:3, :3]))), np.linalg.norm(E[:3, 3])))
            assert res.fitness > 0.8
    steps = np.array(steps)
    assert steps[:, 0].max() < 0.3 and steps[:, 1].max() < 0.01  # 0.22 deg, 3 mm measured


def test_odometry_keeps_the_guess_along_a_featureless_corridor():
    """A plain corridor: along it two scans agree whatever the shift; the step along x is the guess's
    (here 0.1 m while the sensor moved 0.12 m), not a made-up value, and across it the motion is measured."""
    parts = [box_mesh((-150, -0.2, -0.2), (150, 2.2, 0)), box_mesh((-150, -0.2, 3.0), (150, 2.2, 3.2)),
             box_mesh((-150, -0.2, 0), (150, 0, 3)), box_mesh((-150, 2.0, 0), (150, 2.2, 3))]
    v = np.vstack([p[0] for p in parts])
    f = np.vstack([p[1] + 8 * k for k, p in enumerate(parts)])
    scene = MeshScene(v, f, np.repeat(np.arange(4), 12))
    gt = np.array([make_pose(np.eye(3), [0.0, 1.0, 1.2]), make_pose(np.eye(3), [0.12, 1.05, 1.2])])
    scans = simulate_sequence(scene, np.array([0.0, 0.1]), gt, seed=4)
    odo, rng = ScanOdometry(), np.random.default_rng(0)
    guess = make_pose(np.eye(3), [0.1, 0.0, 0.0])
    for s in scans:
        D, _ = odo.step(s.points[subsample(s.points, 0.3, 1500, rng)], guess, s.points)
    assert D[0, 3] == pytest.approx(0.1, abs=0.005)  # the guess
    assert D[1, 3] == pytest.approx(0.05, abs=0.01)  # measured


def _result(T, n_matched, n=1000):
    return IcpResult(T, n_matched / n, 0.02, 5, 0.1, [], n, n_matched)


def test_verifier_drops_a_candidate_that_does_not_move_with_the_sensor():
    """Two candidates after a gap: the map supports both at first; on the next scans the registration of
    the look-alike pulls it 0.5 m from where the odometry carried it: dropped, the other one chosen."""
    right = make_pose(np.eye(3), [1.0, 0.0, 1.2])
    wrong = make_pose(rotvec_to_matrix([0, 0, np.pi]), [6.0, 0.0, 1.2])
    v = Verifier([(right, 0.6, 0.0), (wrong, 0.6, 0.0)], VerifyConfig(min_scans=2))
    step = make_pose(np.eye(3), [0.1, 0.0, 0.0])

    def evaluate(T):
        if np.linalg.norm(T[:2, 3] - [6.0, 0.0]) < 1.0:  # the look-alike: the map pulls it sideways
            return _result(T @ make_pose(np.eye(3), [0.0, 0.5, 0.0]), 600), ""
        return _result(T, 600), ""

    res, why = v.advance(step, evaluate)
    assert res is None and "verifying 1" in why  # the look-alike is already out, but one scan is no proof
    res, why = v.advance(step, evaluate)
    assert res is not None and why == ""
    assert np.allclose(res.T[:3, 3], [1.2, 0.0, 1.2])


def test_verifier_reports_nothing_while_look_alikes_match_as_well():
    """A point-symmetric building (SmallModelIfc2x3 after a 2 s gap in which the sensor turned round):
    two candidates move consistently and match equally; none is chosen (lost, not a wrong pose) unless
    the prediction clearly prefers one."""
    a, b = make_pose(np.eye(3), [1.0, 0.0, 1.2]), make_pose(rotvec_to_matrix([0, 0, np.pi]), [-1.0, 0.0, 1.2])
    step = make_pose(np.eye(3), [0.1, 0.0, 0.0])
    same = lambda T: (_result(T, 650), "")  # noqa: E731
    v = Verifier([(a, 0.65, 0.5), (b, 0.65, 1.0)], VerifyConfig(min_scans=2))
    for _ in range(4):
        res, why = v.advance(step, same)
        assert res is None
    assert "look-alike" in why and len(v.hyps) == 2
    v = Verifier([(a, 0.65, 0.5), (b, 0.65, 12.0)], VerifyConfig(min_scans=2))  # b 3.5 sigma off
    v.advance(step, same)
    res, _ = v.advance(step, same)
    assert res is not None and res.T[0, 3] == pytest.approx(1.2)


def test_a_wall_moved_by_less_than_its_thickness_is_found():
    """A 0.3 m wall moved 0.2 m away from the sensor: its seen face lies inside the planned wall, nearer
    the planned back face (0.1 m) than the front face: such points are far (inside a planned solid), and
    the moved element is explained with the offset along its normal (the fit from no shift finds the back
    face, 0.1 m the other way)."""
    parts = [box_mesh((5.0, -3.0, 0.0), (5.3, 3.0, 2.7)), box_mesh((0.0, -3.0, -0.2), (5.0, 3.0, 0.0))]
    v = np.vstack([p[0] for p in parts])
    f = np.vstack([p[1] + 8 * k for k, p in enumerate(parts)])
    fe = np.repeat([0, 1], 12)
    info = {0: ElementInfo(0, "WALL", "IfcWall", "Ground floor", "Wall"),
            1: ElementInfo(1, "SLAB", "IfcSlab", "Ground floor", "Slab")}
    bim_map = map_from_mesh(v, f, fe, info, 100.0)
    rng = np.random.default_rng(0)
    dev = DeviationCollector(bim_map)
    gy, gz = np.meshgrid(np.arange(-2.5, 2.5, 0.05), np.arange(0.2, 2.5, 0.05))
    for k in range(3):
        wall = np.column_stack([np.full(gy.size, 5.2), gy.ravel(), gz.ravel()])
        wall += rng.normal(0, 0.01, wall.shape)
        floor = np.column_stack([rng.uniform(1, 4.5, 3000), rng.uniform(-2.5, 2.5, 3000), np.zeros(3000)])
        dev.add(k, np.vstack([wall, floor]), (2.0 + 0.1 * k, 0.0, 1.2))
    out = dev.result()
    assert [e["name"] for e in out["elements"]] == ["Wall"]
    assert np.allclose(out["elements"][0]["offset"], [0.2, 0.0, 0.0], atol=0.05)
    assert not out["not_in_bim"]
