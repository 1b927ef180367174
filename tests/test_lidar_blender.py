"""bimloc.localize_lidar through bpy.ops: trajectory, a scan that follows the scene frame, coloured
deviations, BCF written; bad input leaves the scene unchanged."""

import numpy as np
import pytest

from bimloc_addon.formats.trajectory import Trajectory, read_tum, write_tum
from bimloc_addon.lidar.map import ElementInfo, map_from_mesh, write_map
from bimloc_addon.lidar.scans import write_scan_folder
from bimloc_addon.lidar.simulate import box_corridor, corridor_walk, simulate_sequence
from bimloc_addon.render.raycast import MeshScene

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def lidar_inputs(tmp_path_factory):
    out = tmp_path_factory.mktemp("lidar_blender")
    v, f, fe, elements = box_corridor(as_built=False)
    info = {i: ElementInfo(i, g, c, None, n) for i, (n, c, g) in elements.items()}
    write_map(out / "map.ply", map_from_mesh(v, f, fe, info, 30.0))
    ts, gt = corridor_walk(25, speed_m_s=1.5, start_x=2.5)
    world = MeshScene(*box_corridor(as_built=True)[:3])
    write_scan_folder(out / "scans", simulate_sequence(world, ts, gt, seed=7))
    write_tum(out / "init.txt", Trajectory(ts[:1], gt[:1]))
    return out, ts, gt


def test_localize_lidar_operator_builds_a_scrubbable_result(bpy_scene, lidar_inputs, tmp_path):
    import bpy

    out, ts, gt = lidar_inputs
    rc = bpy.ops.bimloc.localize_lidar(map_path=str(out / "map.ply"), scans_path=str(out / "scans"),
                                       init_path=str(out / "init.txt"),
                                       trajectory_out=str(tmp_path / "t.txt"),
                                       bcf_out=str(tmp_path / "d.bcfzip"), preview_points=500, frame_start=1)
    assert rc == {"FINISHED"}
    coll = bpy.data.collections["BIMLoc LiDAR"]
    names = {o.name for o in coll.objects}
    assert {"LiDAR trajectory", "LiDAR sensor", "LiDAR scan", "LiDAR deviations"} <= names
    traj = read_tum(tmp_path / "t.txt")
    assert np.max(np.linalg.norm(traj.positions - gt[:, :3, 3], axis=1)) < 0.03
    assert (tmp_path / "d.bcfzip").stat().st_size > 0
    scene = bpy_scene
    scan = bpy.data.objects["LiDAR scan"]
    sensor = bpy.data.objects["LiDAR sensor"]
    for frame in (1, 13, 25):
        scene.frame_set(frame)
        assert scan.data.name == f"LiDAR scan {frame - 1:05d}"
        # the scan's points lie around the sensor's keyframed position at that frame
        co = np.empty(3 * len(scan.data.vertices), dtype=np.float32)
        scan.data.vertices.foreach_get("co", co)
        centre = np.array(sensor.matrix_world.translation)
        assert np.allclose(centre, gt[frame - 1, :3, 3], atol=0.03)
        assert np.median(np.linalg.norm(co.reshape(-1, 3) - centre, axis=1)) < 8.0
    dev = bpy.data.objects["LiDAR deviations"]
    assert list(dev["bimloc_deviating_elements"]) == [next(g for n, c, g in box_corridor(False)[3].values()
                                                          if n == "Column 0")]
    assert dev.data.color_attributes.get("Col") is not None


def test_bad_input_reports_an_error_and_leaves_the_scene(bpy_scene, lidar_inputs, tmp_path):
    import bpy

    out, _, _ = lidar_inputs
    (tmp_path / "scans").mkdir()
    (tmp_path / "scans" / "1.000000.pcd").write_text("not a pcd\n")
    n_before = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match=r"1\.000000\.pcd.*not a PCD"):
        bpy.ops.bimloc.localize_lidar(map_path=str(out / "map.ply"), scans_path=str(tmp_path / "scans"),
                                      init_path=str(out / "init.txt"))
    assert len(bpy.data.objects) == n_before and "BIMLoc LiDAR" not in bpy.data.collections
