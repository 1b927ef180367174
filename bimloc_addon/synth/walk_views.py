"""What a walk's keyframes see: vanishing directions from the BIM edges in view, and views that are
degenerate on purpose (a blank wall, a corner with one direction, clutter).

``vanishing_directions``: the as-planned BIM's feature edges (creases over 30 deg) projected with
occlusion by the as-built world, grouped by 3D direction (within 8 deg); a direction counts when at
least two distinct lines (5 cm apart) along it show 25 px or more each in the full-size image, 80 px
in all. A keyframe is well-posed when it shows two directions or more.

Degenerate views are searched with a 96 x 72 raycast of the as-built world at candidate poses:
``blank_wall`` one wall plane fills 98% of the view, under 1.2 m away; ``corner`` two vertical wall
planes 60-120 deg apart fill 97%, under 2.6 m, and at most one vanishing direction shows; ``clutter``
objects not in the BIM fill 35% or more.
"""

from __future__ import annotations

import numpy as np

from ..camera import Intrinsics
from ..render.edges import feature_edges, project_edges
from ..render.raycast import MeshScene
from ..transforms import pose_from_yaw_pitch_roll

DIR_TOL_DEG = 8.0
LINE_SEP_M = 0.05
MIN_LINE_PX = 25.0
MIN_DIR_PX = 80.0
STEP_PX = 3.0


class ViewChecker:
    def __init__(self, planned: MeshScene, built: MeshScene, built_materials: np.ndarray, intr: Intrinsics):
        self.edges = feature_edges(planned.vertices, planned.faces, 30.0)
        self.built = built
        self.materials = built_materials  # material per as-built mesh (index = face_element)
        self.intr = intr
        self.scale = 640.0 / intr.width  # thresholds are for a 640 px wide image
        self.low = intr.scaled(96.0 / intr.width)  # keeps the lens model: rays through distorted pixels
        self.low_rays = self.low.rays(self.low.pixel_grid())

    def vanishing_directions(self, T: np.ndarray) -> list[dict]:
        """Directions (unit, world) with their visible image length (px, 640-wide) and line count."""
        pe = project_edges(self.edges, self.intr, T, scene=self.built, step_px=STEP_PX, min_run_px=6.0)
        if len(pe) == 0:
            return []
        E = self.edges[pe.edge_index]
        d = E[:, 1] - E[:, 0]
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        big = np.argmax(np.abs(d), axis=1)
        d *= np.sign(d[np.arange(len(d)), big])[:, None]
        left = np.ones(len(d), dtype=bool)
        out = []
        cos_tol = np.cos(np.radians(DIR_TOL_DEG))
        while left.any():
            idx = np.flatnonzero(left)
            u, cnt = np.unique(np.round(d[idx] * 20), axis=0, return_counts=True)  # densest direction first
            seed = u[np.argmax(cnt)] / 20
            seed /= np.linalg.norm(seed)
            member = idx[np.abs(d[idx] @ seed) >= cos_tol]
            if not len(member):
                member = idx[:1]
            left[member] = False
            dd = d[member].mean(0)
            dd /= np.linalg.norm(dd)
            # distinct lines: points projected on the plane normal to dd, 5 cm cells
            p = pe.points_world[member]
            perp = p - np.outer(p @ dd, dd)
            key = np.floor(perp / LINE_SEP_M).astype(np.int64)
            _, line, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
            px_len = count * STEP_PX * self.scale
            lines = int((px_len >= MIN_LINE_PX).sum())
            total = float(px_len.sum())
            if lines >= 2 and total >= MIN_DIR_PX:
                out.append(
                    {
                        "direction": [round(float(x), 4) for x in dd],
                        "length_px": round(total, 1),
                        "lines": lines,
                    }
                )
        return out

    def well_posed(self, T) -> bool:
        return len(self.vanishing_directions(T)) >= 2

    def classify(self, T: np.ndarray) -> str | None:
        """'blank_wall', 'corner', 'clutter' or None from a low-resolution raycast at pose T (rays through
        the distorted pixels of the real lens, 96 px wide)."""
        d_world = self.low_rays @ T[:3, :3].T
        t, face = self.built.cast(np.broadcast_to(T[:3, 3], d_world.shape), d_world)
        hit = face >= 0
        n = hit.size
        f = np.maximum(face, 0)
        mats = np.where(hit, self.materials[self.built.face_element[f]], "")
        if (mats == "clutter").sum() >= 0.35 * n:
            return "clutter"
        if not hit.all():
            return None
        depth = t * self.low_rays[:, 2]
        plane = self.built.face_plane[face]
        planes, counts = np.unique(plane, return_counts=True)
        order = np.argsort(-counts)
        wall = mats == "wall"
        if counts[order[0]] >= 0.98 * n and depth.max() < 1.2 and wall.mean() > 0.98:
            return "blank_wall"
        if (
            len(order) >= 2
            and counts[order[:2]].sum() >= 0.97 * n
            and depth.max() < 2.6
            and wall.mean() > 0.97
        ):
            nrm = [self.built.plane_normals[planes[k]] for k in order[:2]]
            vertical = all(abs(x[2]) < 0.1 for x in nrm)
            ang = np.degrees(np.arccos(np.clip(abs(float(np.dot(nrm[0], nrm[1]))), 0, 1)))
            if vertical and ang > 60 and len(self.vanishing_directions(T)) <= 1:
                return "corner"
        return None


def camera_pose(xy, yaw_deg: float, z: float, pitch_deg: float) -> np.ndarray:
    return pose_from_yaw_pitch_roll((xy[0], xy[1], z), np.radians(yaw_deg), np.radians(pitch_deg), 0.0)


def find_degenerate(checker: ViewChecker, plan, poly, kind: str, z: float, pitch_deg: float, rng):
    """(vertex k, spot xy, yaw_deg) of a view of ``kind`` reachable by a straight free leg from route
    vertex k, or None. blank_wall: 0.8 m in front of a wall the vertex faces 1-4 m away; corner: up to
    1.5 m along a direction from the vertex."""
    verts = rng.permutation(len(poly))
    yaws = rng.permutation(np.arange(0.0, 360.0, 10.0))
    for k in verts:
        p = poly[k]
        for yaw in yaws:
            u = np.array([np.cos(np.radians(yaw)), np.sin(np.radians(yaw))])
            if kind == "blank_wall":
                t, face = checker.built.cast(np.array([[p[0], p[1], z]]), np.array([[u[0], u[1], 0.0]]))
                if face[0] < 0 or not (1.0 <= t[0] <= 4.0):
                    continue
                nrm = checker.built.face_normals[face[0]]
                if abs(nrm[2]) > 0.1:
                    continue
                nh = nrm[:2] / np.linalg.norm(nrm[:2])
                if nh @ u > 0:
                    nh = -nh
                hit = p + u * t[0]
                spots = [(hit + nh * 0.8, float(np.degrees(np.arctan2(-nh[1], -nh[0]))))]
            else:
                spots = [(p + u * s, float(yaw)) for s in (0.0, 0.5, 1.0, 1.5)]
            for spot, view_yaw in spots:
                if not _leg_free(plan, p, spot):
                    continue
                if checker.classify(camera_pose(spot, view_yaw, z, pitch_deg)) == kind:
                    return int(k), spot, view_yaw
    return None


def clutter_pile(checker: ViewChecker, plan, poly, samples, z: float, rng):
    """(vertex k, yaw_deg, boxes) for a pile of boxes 1.4-2.2 m in front of route vertex k, against a
    wall, clear of the route (0.5 m); None when no vertex has room."""
    for k in rng.permutation(len(poly)):
        p = poly[k]
        for yaw in rng.permutation(np.arange(0.0, 360.0, 15.0)):
            u = np.array([np.cos(np.radians(yaw)), np.sin(np.radians(yaw))])
            t, face = checker.built.cast(np.array([[p[0], p[1], z]]), np.array([[u[0], u[1], 0.0]]))
            if face[0] < 0 or not (2.2 <= t[0] <= 3.6):
                continue
            centre = p + u * (t[0] - 0.55)
            side = np.array([-u[1], u[0]])
            pts = centre + np.outer(np.linspace(-0.9, 0.9, 7), side)
            pts = np.vstack([pts, pts - u * 0.5])
            if not plan.is_free(pts).all():
                continue
            from scipy.spatial import cKDTree

            if cKDTree(samples).query(pts)[0].min() < 0.6:
                continue
            return int(k), float(yaw), _pile(centre, u, plan.floor_z, rng)
    return None


def _pile(centre, u, floor_z, rng) -> list[dict]:
    """Six boxes in a 3 x 2 block (axis-aligned, jittered) and three stacked on top."""
    side = np.array([-u[1], u[0]])
    out = []
    for k in range(6):
        sx, sy, sz = rng.uniform(0.45, 0.6), rng.uniform(0.45, 0.6), rng.uniform(0.5, 1.0)
        c = centre + side * (k % 3 - 1) * 0.6 - u * (0.25 if k < 3 else -0.25) + rng.uniform(-0.04, 0.04, 2)
        out.append({"center": c, "size": (sx, sy, sz), "base": 0.0})
    for k in range(6, 9):
        under = out[k - 3]
        sz = rng.uniform(0.3, 0.5)
        out.append(
            {
                "center": under["center"],
                "size": (under["size"][0] * 0.8, under["size"][1] * 0.8, sz),
                "base": under["size"][2],
            }
        )
    return [
        {
            "kind": "clutter",
            "not_in_bim": True,
            "switch": "degenerate",
            "name": f"Clutter box {i}",
            "center_m": [
                float(b["center"][0]),
                float(b["center"][1]),
                floor_z + b["base"] + b["size"][2] / 2,
            ],
            "size_m": [float(s) for s in b["size"]],
        }
        for i, b in enumerate(out)
    ]


def _leg_free(plan, a, b) -> bool:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / (plan.cell_m * 0.5))))
    s = a + np.linspace(0, 1, n)[:, None] * (b - a)
    return bool(plan.is_free(s).all())
