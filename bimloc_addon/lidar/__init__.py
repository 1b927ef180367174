"""LiDAR scans tracked in a BIM-sampled map (point-to-plane ICP) and as-planned/as-built deviations.

Frames: scan points are in the sensor frame; poses are sensor-to-world ``T_ws`` (4x4 float64) in the BIM
frame (metres, Z up).

- ``scans``: readers (PCD/PLY, KITTI .bin, folders, ROS1/ROS2 bags) and a folder writer
- ``map``: the map (points, outward normals, element per point, triangles), storeys by height
- ``icp``: one robust, normal-gated, degeneracy-aware point-to-plane registration
- ``tracker``: prediction, deskewing, loss detection, recovery, global initialisation
- ``deviations``: far points per element (moved elements) and not-in-BIM clusters
- ``bcf``: BCF 2.1 topics with viewpoints and raycast snapshots
- ``pipeline``: a map and a scan sequence to a trajectory and deviations (``localize-lidar``, the demo)
- ``simulate``: a VLP-16 raycast into a mesh, and a small box corridor, for tests and benchmarks
"""
