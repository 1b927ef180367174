"""Demo step: a SLAM session of the corridor building (its rough trajectory and a scan cloud, in the SLAM's
own frame) aligned to the BIM with 4 picked point pairs and ICP, then evaluated against ground truth."""

from __future__ import annotations

import numpy as np

from .. import align
from ..fileio import write_json
from ..formats.clouds import PointCloud, write_cloud
from ..formats.trajectory import Trajectory, write_tum
from ..metrics import evaluate
from ..transforms import axis_rotation, make_pose, rotation_angle


def _scene(out, seed: int):
    """The small corridor building (model.ifc), its map, the walk's ground truth and rough poses."""
    from ..bim.model import load_model
    from ..synth.building import corridor_building
    from ..synth.corridor import waypoints
    from ..synth.ifc_write import write_ifc
    from ..synth.walk import Walk, rough_poses

    write_ifc(corridor_building(2), out / "model.ifc", seed_name="demo-align")
    v, f, _ = load_model(out / "model.ifc").combined()
    walk = Walk(waypoints(2), height_m=1.5, pitch_deg=-4.0, speed_m_s=1.4, turn_deg_s=60.0, seed=seed)
    rel = np.arange(0.0, walk.duration, 0.5)
    gt = np.array([walk.pose(t) for t in rel])
    rough, _ = rough_poses(gt, rel, seed)
    return v, f, Trajectory(1.0e9 + rel, gt), Trajectory(1.0e9 + rel, rough)


def step(ctx) -> dict:
    """A SLAM cloud and its rough trajectory aligned to the BIM (point pairs + ICP), evaluated (ATE)."""
    out = ctx["out"] / "align"
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(ctx.get("seed", 0))
    v, f, gt, rough = _scene(out, ctx.get("seed", 0))
    map_pts, map_nrm = align.sample_mesh(v, f, spacing_m=0.05, seed=1)
    # What the SLAM saw: the model near the walk (resampled, 1 cm noise), in its own frame.
    pool, _ = align.sample_mesh(v, f, spacing_m=0.05, seed=2)
    near = np.min(np.linalg.norm(pool[:, None, :2] - gt.positions[None, ::4, :2], axis=2), axis=1) < 5.0
    scan = pool[near] + rng.normal(scale=0.01, size=(int(near.sum()), 3))
    T_slam = make_pose(axis_rotation("z", np.radians(38.0)), [12.0, -7.0, 0.4])  # BIM -> SLAM, unknown
    cloud = PointCloud(align.transform_points(T_slam, scan)).decimated(80_000, seed=3)
    write_cloud(out / "slam_cloud.ply", cloud)
    rough_slam = rough.transformed(world=T_slam)
    write_tum(out / "slam_trajectory.txt", rough_slam, header="rough trajectory in the SLAM frame")
    write_tum(out / "gt.txt", gt, header="ground truth, BIM frame")
    # Four picks (building corners / column edges) with 2 cm picking noise on the cloud side.
    targets = np.array([[0.0, 0.0, 0.0], [12.0, 10.0, 0.0], [12.0, 0.0, 3.2], [0.0, 10.0, 3.2]])
    picks = align.transform_points(T_slam, targets) + rng.normal(scale=0.02, size=targets.shape)
    align.write_pairs(out / "pairs.json", picks, targets)
    pairs = align.solve_pairs(picks, targets)
    refined = align.icp(cloud.points, map_pts, map_nrm, init=pairs.matrix)
    refined.method, refined.residuals_m = "pairs+icp", pairs.residuals_m
    align.write_transform(out / "transform.json", refined)
    aligned = rough_slam.transformed(world=refined.matrix)
    write_tum(out / "trajectory_bim.txt", aligned, header="rough trajectory aligned to the BIM (pairs + ICP)")
    E = refined.matrix @ T_slam  # identity when the alignment is exact
    before = evaluate(gt, rough_slam)
    after = evaluate(gt, aligned)
    write_json(out / "evaluation.json", after)
    return {
        "pairs: rmse / worst residual": f"{pairs.rmse_m * 100:.1f} / {max(pairs.residuals_m) * 100:.1f} cm",
        "ICP: fitness, inlier rmse": f"{refined.fitness:.3f}, {refined.rmse_m * 100:.2f} cm",
        "alignment error vs truth": f"{np.linalg.norm(E[:3, 3]) * 100:.2f} cm, "
                                    f"{np.degrees(rotation_angle(E[:3, :3])):.3f}°",
        "ATE of the rough trajectory, SLAM frame": f"{before['ate_trans_m']['rmse']:.2f} m",
        "ATE after alignment (rmse, max)": f"{after['ate_trans_m']['rmse']:.3f} m, "
                                           f"{after['ate_trans_m']['max']:.3f} m; "
                                           f"{after['ate_rot_deg']['rmse']:.2f}° rmse",
    }
