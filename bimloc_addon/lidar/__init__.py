"""LiDAR scans tracked in a BIM-sampled map (point-to-plane ICP) and as-planned/as-built deviations.

Frames: scan points are in the sensor frame; poses are sensor-to-world ``T_ws`` (4x4 float64) in the BIM
frame (metres, Z up).
"""
