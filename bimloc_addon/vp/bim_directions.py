"""The BIM's dominant (Manhattan) directions from its surfaces, and the VPs they predict in a camera.

``dominant_directions(vertices, faces)`` returns M (3x3 rotation, world frame): columns are the three
orthogonal directions that most of the model's surface area faces, the third the one nearest world +Z
(pointing up), the first the horizontal one nearest world +X (heading in [-45°, 45°)), right-handed.
Buildings are not always axis-aligned: the horizontal pair comes from the area-weighted histogram of
wall normal headings folded modulo 90°, then all three are refined together on the normals.

``predicted_vps(R_wc, M, intr)`` gives the VPs and VLs a camera at rotation R_wc sees analytically,
VP_k = K · R_wcᵀ · M[:, k] (the same ``VanishingPoint``/``VanishingLine`` records as the detector, in the
pinhole camera of ``intr``).
"""

from __future__ import annotations

import numpy as np

from ..camera import Intrinsics
from ..errors import GeometryError
from ..transforms import nearest_rotation
from .manhattan import VanishingLine, VanishingPoint, vanishing_line, vp_pixel


def face_normals_areas(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """Unit face normals (M, 3) and areas (M,) in m²; degenerate faces get area 0."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    c = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.linalg.norm(c, axis=1)
    return c / np.maximum(norm, 1e-300)[:, None], 0.5 * norm


def dominant_directions(vertices, faces, vertical_tol_deg: float = 20.0,
                        inlier_deg: tuple[float, ...] = (10.0, 5.0, 2.0)) -> np.ndarray:
    """3x3 rotation whose columns are the model's dominant directions (world frame; third ≈ +Z).

    Steps: (1) vertical: the area-weighted principal axis of the normals within ``vertical_tol_deg`` of
    ±Z (floors, ceilings, slabs), or, without them, the direction the wall normals are orthogonal to;
    (2) heading: the peak of the 0.5°-bin, area-weighted histogram of the wall normals' headings folded
    modulo 90° (smoothed over ±1.5°); (3) refinement: normals within ``inlier_deg`` of ±M[:, k] are
    assigned to k and M is the rotation nearest Σ area · sign · n e_kᵀ (orthogonal Procrustes), once per
    inlier angle, coarse to fine (a pitched roof or a curved wall does not tilt the frame).
    """
    n, area = face_normals_areas(vertices, faces)
    keep = area > 0
    n, area = n[keep], area[keep]
    if area.sum() <= 0:
        raise GeometryError("dominant_directions: the mesh has no faces with area")
    z = np.array([0.0, 0.0, 1.0])
    cos_v = np.cos(np.radians(vertical_tol_deg))
    flat = np.abs(n[:, 2]) >= cos_v
    walls = np.abs(n[:, 2]) <= np.sin(np.radians(vertical_tol_deg))
    if area[flat].sum() > 0:
        S = (n[flat] * area[flat, None]).T @ n[flat]
        up = np.linalg.eigh(S)[1][:, -1]
    elif area[walls].sum() > 0:
        S = (n[walls] * area[walls, None]).T @ n[walls]
        up = np.linalg.eigh(S)[1][:, 0]
    else:
        raise GeometryError("dominant_directions: no horizontal or vertical surfaces to define directions")
    up = up if up @ z >= 0 else -up
    # headings of the wall normals in the plane orthogonal to up, folded modulo 90 deg
    e1 = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 -= (e1 @ up) * up  # world x projected on the horizontal plane: headings count from it
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    side = np.abs(n @ up) <= np.sin(np.radians(vertical_tol_deg))
    if area[side].sum() <= 0:
        raise GeometryError("dominant_directions: no walls (vertical surfaces) for the horizontal directions")
    heading = np.degrees(np.arctan2(n[side] @ e2, n[side] @ e1)) % 90.0
    hist, edges = np.histogram(heading, bins=180, range=(0.0, 90.0), weights=area[side])
    kernel = np.exp(-0.5 * (np.arange(-6, 7) * 0.5 / 1.0) ** 2)
    smooth = np.convolve(np.concatenate([hist[-6:], hist, hist[:6]]), kernel, mode="same")[6:-6]
    peak = 0.5 * (edges[np.argmax(smooth)] + edges[np.argmax(smooth) + 1])
    a = np.radians(peak)
    h0 = np.cos(a) * e1 + np.sin(a) * e2
    M = np.column_stack([h0, np.cross(up, h0), up])
    for tol_deg in inlier_deg:
        c = np.cos(np.radians(tol_deg))
        C = n @ M
        k = np.argmax(np.abs(C), axis=1)
        best = np.abs(C[np.arange(len(n)), k])
        sel = best >= c
        if not sel.any():
            break
        sign = np.sign(C[np.arange(len(n)), k])[sel]
        B = np.zeros((3, 3))
        for axis in range(3):
            m = k[sel] == axis
            if m.any():
                B[:, axis] = (n[sel][m] * (area[sel][m] * sign[m])[:, None]).sum(axis=0)
        if np.linalg.matrix_rank(B) < 3:  # a direction without support: keep the histogram's frame
            break
        M = nearest_rotation(B)
    return canonical_world_frame(M)


def canonical_world_frame(M: np.ndarray) -> np.ndarray:
    """Reorder/resign the columns of a rotation: third nearest +Z and up, first the horizontal one with
    heading in [-45°, 45°) (nearest +X), right-handed."""
    cols = [M[:, i] for i in range(3)]
    v = max(range(3), key=lambda i: abs(cols[i][2]))
    up = cols[v] * (1.0 if cols[v][2] >= 0 else -1.0)
    rest = [cols[i] for i in range(3) if i != v]
    cands = rest + [-r for r in rest]
    headings = [np.degrees(np.arctan2(r[1], r[0])) for r in cands]
    inside = [i for i, h in enumerate(headings) if -45.0 <= h < 45.0]
    h0 = cands[inside[0]] if inside else cands[int(np.argmax([r[0] for r in cands]))]
    return np.column_stack([h0, np.cross(up, h0), up])


def predicted_vps(R_wc: np.ndarray, M_world: np.ndarray, intr: Intrinsics) -> tuple[list[VanishingPoint],
                                                                                  list[VanishingLine]]:
    """VPs (VP_k = K R_wcᵀ M[:, k], by axis) and VLs (``vls[k]`` joins the VPs of the other two axes)
    that a camera with rotation ``R_wc`` sees of the world directions ``M_world``; confidence 1."""
    R = np.asarray(R_wc, dtype=np.float64).T @ np.asarray(M_world, dtype=np.float64)
    pin = intr.pinhole()
    vps = []
    for k in range(3):
        d = R[:, k] * (1.0 if R[2, k] >= 0 else -1.0)
        vps.append(VanishingPoint(k, d, vp_pixel(d, pin), 1.0, 0, 0.0, 0.0))
    vls = [vanishing_line(R[:, k], pin, tuple(a for a in range(3) if a != k)) for k in range(3)]
    return vps, vls
