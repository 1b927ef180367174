"""BCF 2.1 export of deviations: the zip's layout, valid XML, a camera that looks at the element, and a
snapshot raycast from the BIM with the deviating points drawn in."""

import xml.etree.ElementTree as ET
import zipfile

import numpy as np

from bimloc_addon.formats.trajectory import Trajectory
from bimloc_addon.lidar.bcf import read_bcf_topics, write_bcf
from bimloc_addon.lidar.map import ElementInfo, map_from_mesh
from bimloc_addon.lidar.simulate import box_corridor
from bimloc_addon.transforms import make_pose


def _deviations():
    v, f, fe, elements = box_corridor(as_built=False)
    info = {i: ElementInfo(i, g, c, "Ground floor", n) for i, (n, c, g) in elements.items()}
    bim_map = map_from_mesh(v, f, fe, info, 10.0)
    column = next(i for i, (n, _, _) in elements.items() if n == "Column 0")
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(6.7, 7.0, 200), np.full(200, 1.6), rng.uniform(0.0, 3.0, 200)])
    dev = {"elements": [{**bim_map.element_label(column), "offset": [0.7, 0.0, 0.0], "offset_m": 0.7,
                         "mean_distance_m": 0.4, "n_points": 200, "n_scans": 40,
                         "centroid": [6.85, 1.6, 1.5]}],
           "not_in_bim": [{"centroid": [10.4, 0.5, 0.5], "extent_m": [0.8, 0.6, 1.0], "n_scans": 30,
                           "mean_distance_m": 0.3, "n_points": 50}],
           "points": pts, "labels": np.zeros(len(pts), dtype=int)}
    traj = Trajectory(np.array([0.0, 1.0]), np.array([make_pose(np.eye(3), [3.0, 1.0, 1.2]),
                                                      make_pose(np.eye(3), [5.0, 1.0, 1.2])]))
    return bim_map, dev, traj, elements[column][2]


def test_bcfzip_layout_xml_camera_and_snapshot(tmp_path):
    import cv2

    bim_map, dev, traj, guid = _deviations()
    topics = write_bcf(tmp_path / "d.bcfzip", dev, bim_map, traj, include_clutter=True,
                       model_file="model.ifc")
    assert len(topics) == 2
    with zipfile.ZipFile(tmp_path / "d.bcfzip") as z:
        names = set(z.namelist())
        assert ET.fromstring(z.read("bcf.version")).get("VersionId") == "2.1"
        for t in topics:
            assert {f"{t}/markup.bcf", f"{t}/viewpoint.bcfv", f"{t}/snapshot.png"} <= names
            markup = ET.fromstring(z.read(f"{t}/markup.bcf"))
            assert markup.find("Topic").get("Guid") == t
            assert markup.find("Topic/CreationAuthor").text == "BIMLoc"
            assert markup.find("Viewpoints/Viewpoint").text == "viewpoint.bcfv"
        png = np.frombuffer(z.read(f"{topics[0]}/snapshot.png"), np.uint8)
    img = cv2.imdecode(png, cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3)
    red = (img[:, :, 2] > 200) & (img[:, :, 1] < 80) & (img[:, :, 0] < 80)
    assert red.sum() > 100  # the deviating points are drawn
    first = read_bcf_topics(tmp_path / "d.bcfzip")
    by_guid = {t["guid"]: t for t in first}
    element_topic = by_guid[topics[0]]
    assert element_topic["selected"] == [guid] and "0.70 m" in element_topic["title"]
    cam = element_topic["camera"]
    to_target = np.subtract(dev["elements"][0]["centroid"], cam["CameraViewPoint"])
    assert np.dot(to_target / np.linalg.norm(to_target), cam["CameraDirection"]) > 0.999
    assert abs(np.dot(cam["CameraDirection"], cam["CameraUpVector"])) < 1e-6
    assert cam["CameraUpVector"][2] > 0.9
    assert by_guid[topics[1]]["selected"] == []
    # the same deviations give the same topic GUIDs (stable for re-exports)
    assert write_bcf(tmp_path / "again.bcfzip", dev, bim_map, traj, include_clutter=True) == topics
