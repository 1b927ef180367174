"""Rigid and similarity transforms as float64 4x4 matrices; quaternions are Hamilton, (x, y, z, w).

Poses are camera-to-world ``T_wc`` in the BIM frame (metres, Z up) with OpenCV camera axes
(x right, y down, z forward).
"""

from __future__ import annotations

import numpy as np


def make_pose(R: np.ndarray, t) -> np.ndarray:
    """4x4 from a 3x3 rotation and a translation."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 (no scale)."""
    R = T[:3, :3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ T[:3, 3]
    return Ti


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Transform Nx3 points by a 4x4."""
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix from a Hamilton quaternion (x, y, z, w); normalised first."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Hamilton quaternion (x, y, z, w) with w >= 0 from a rotation matrix (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rotvec_to_matrix(rotvec) -> np.ndarray:
    """Rodrigues: rotation vector (axis * angle, radians) to matrix."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(rotvec)
    if theta < 1e-15:
        return np.eye(3)
    k = rotvec / theta
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * K + (1 - np.cos(theta)) * (K @ K)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Inverse of rotvec_to_matrix (angle in [0, pi])."""
    q = matrix_to_quat(R)
    s = np.linalg.norm(q[:3])
    if s < 1e-15:
        return np.zeros(3)
    angle = 2.0 * np.arctan2(s, q[3])
    return q[:3] / s * angle


def rotation_angle(R: np.ndarray) -> float:
    """Angle of a rotation matrix in radians, in [0, pi] (atan2 form: precise near 0 and pi)."""
    s = 0.5 * np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return float(np.arctan2(s, (np.trace(R) - 1.0) / 2.0))


def rotation_error_rad(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle between two rotations, radians."""
    return rotation_angle(R_a.T @ R_b)


def axis_rotation(axis: str, angle: float) -> np.ndarray:
    """Right-handed rotation by ``angle`` radians about 'x', 'y' or 'z'."""
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    if axis == "z":
        return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    raise ValueError(f"axis must be 'x', 'y' or 'z', not {axis!r}")


# A level OpenCV camera looking along world +X: camera x (right) = world -Y, y (down) = world -Z,
# z (forward) = world +X. Columns are the camera axes in world coordinates.
R_LEVEL_ALONG_X = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rotation_from_yaw_pitch_roll(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Camera-to-world rotation (OpenCV axes) from angles in radians (DESIGN.md convention).

    ``yaw``: heading of the optical axis about world Z (0 = along +X, pi/2 = along +Y).
    ``pitch``: elevation of the optical axis (negative = looking down).
    ``roll``: rotation about the optical axis; positive turns the camera's x axis towards its y axis,
    i.e. the image frame turns clockwise as the camera looks out (the scene then appears to turn
    counter-clockwise in the picture). Applied as yaw, then pitch, then roll to a level camera.
    """
    # Elevation: rotating about camera x by +a moves the forward axis towards camera -y (up).
    return axis_rotation("z", yaw) @ R_LEVEL_ALONG_X @ axis_rotation("x", pitch) @ axis_rotation("z", roll)


def yaw_pitch_roll_from_rotation(R_wc: np.ndarray) -> tuple[float, float, float]:
    """Inverse of rotation_from_yaw_pitch_roll (radians); yaw and roll are ill-defined when looking
    straight up or down."""
    fwd = R_wc[:, 2]
    yaw = float(np.arctan2(fwd[1], fwd[0]))
    pitch = float(np.arcsin(np.clip(fwd[2], -1.0, 1.0)))
    R0 = axis_rotation("z", yaw) @ R_LEVEL_ALONG_X @ axis_rotation("x", pitch)
    Rr = R0.T @ R_wc
    roll = float(np.arctan2(Rr[1, 0], Rr[0, 0]))
    return yaw, pitch, roll


def pose_from_yaw_pitch_roll(position, yaw: float, pitch: float, roll: float) -> np.ndarray:
    """Camera-to-world 4x4 from a position (metres) and angles (radians)."""
    return make_pose(rotation_from_yaw_pitch_roll(yaw, pitch, roll), position)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world pose (OpenCV axes) at ``eye`` looking at ``target`` with world ``up`` upwards."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: view direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_pose(np.column_stack([x, y, z]), eye)


def slerp(q0, q1, alpha: float) -> np.ndarray:
    """Spherical interpolation of (x, y, z, w) quaternions, alpha in [0, 1]."""
    q0 = np.asarray(q0, dtype=np.float64) / np.linalg.norm(q0)
    q1 = np.asarray(q1, dtype=np.float64) / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + alpha * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - alpha) * theta) * q0 + np.sin(alpha * theta) * q1) / np.sin(theta)


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, alpha: float) -> np.ndarray:
    """Linear position, slerp rotation between two poses; alpha in [0, 1]."""
    q = slerp(matrix_to_quat(T0[:3, :3]), matrix_to_quat(T1[:3, :3]), alpha)
    return make_pose(quat_to_matrix(q), (1 - alpha) * T0[:3, 3] + alpha * T1[:3, 3])


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """Closest rotation matrix (Frobenius) to a 3x3 matrix."""
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt
