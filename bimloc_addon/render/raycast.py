"""Raycasting a triangle mesh with open3d's RaycastingScene (CPU, BVH).

Views use the OpenCV camera model: ``depth`` is the z-depth along the optical axis in metres (0 where
nothing is hit), ``range`` the distance along the ray, ``normal`` the world-frame unit normal of the hit
face turned to face the camera, ``element`` the element index of the hit face (-1 for none).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics

NO_HIT = -1


@dataclass
class View:
    depth: np.ndarray  # (H, W) float32 z-depth, m; 0 = no hit
    range: np.ndarray  # (H, W) float32 ray length, m; inf = no hit
    normal: np.ndarray  # (H, W, 3) float32 world-frame normals facing the camera
    element: np.ndarray  # (H, W) int32 element index, -1 = no hit
    face: np.ndarray  # (H, W) int64 triangle index, -1 = no hit

    @property
    def hit(self) -> np.ndarray:
        return self.element != NO_HIT


class MeshScene:
    """A static triangle mesh (float64 world vertices, int faces, element index per face) to raycast."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, face_element: np.ndarray | None = None):
        import open3d as o3d

        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self.face_element = (np.arange(len(self.faces), dtype=np.int32) if face_element is None
                             else np.asarray(face_element, dtype=np.int32))
        # open3d raycasts in float32: subtract a local origin so large site coordinates keep precision.
        self.origin = self.vertices.mean(axis=0) if len(self.vertices) else np.zeros(3)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor((self.vertices - self.origin).astype(np.float32)),
                                  o3d.core.Tensor(self.faces.astype(np.uint32)))
        v = self.vertices[self.faces]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        self.face_normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)

    def cast(self, origins: np.ndarray, dirs: np.ndarray):
        """Cast rays (Nx3 world origins, Nx3 unit directions). Returns (t, face) with t = inf, face = -1
        where nothing is hit."""
        import open3d as o3d

        rays = np.hstack([np.asarray(origins, dtype=np.float64) - self.origin, dirs]).astype(np.float32)
        ans = self._scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        face = ans["primitive_ids"].numpy().astype(np.int64)
        miss = ~np.isfinite(t)
        face[miss] = NO_HIT
        return t, face

    def render(self, intr: Intrinsics, T_wc: np.ndarray) -> View:
        """Raycast one view of the pinhole part of ``intr`` at camera-to-world pose ``T_wc``."""
        h, w = intr.height, intr.width
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        d_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
        norm = np.linalg.norm(d_cam, axis=1)
        d_world = (d_cam / norm[:, None]) @ T_wc[:3, :3].T
        t, face = self.cast(np.broadcast_to(T_wc[:3, 3], d_world.shape), d_world)
        hit = face != NO_HIT
        depth = np.where(hit, t / norm, 0.0)
        normal = np.zeros((len(t), 3))
        normal[hit] = self.face_normals[face[hit]]
        flip = np.einsum("ij,ij->i", normal, d_world) > 0
        normal[flip] *= -1
        element = np.full(len(t), NO_HIT, dtype=np.int32)
        element[hit] = self.face_element[face[hit]]
        return View(depth.reshape(h, w).astype(np.float32), t.reshape(h, w).astype(np.float32),
                    normal.reshape(h, w, 3).astype(np.float32), element.reshape(h, w), face.reshape(h, w))
