"""Raycasting a triangle mesh with open3d's RaycastingScene (CPU, Embree BVH).

Views use the OpenCV camera model (pinhole part of the intrinsics; pixel (0, 0)'s centre at (0, 0)):
``depth`` is the z-depth along the optical axis in metres (0 where nothing is hit), ``range`` the
distance along the ray (inf for no hit), ``normal`` the world-frame unit normal of the hit face turned
to face the camera, ``element`` the element index of the hit face (-1 for none), ``plane`` the index of
the hit face's plane (coplanar faces share one; -1 for none), ``face`` the hit triangle.

Speed: ray directions are cached per intrinsics, and by default (``stride=2``) only every second pixel
in each direction is cast; a 2x2 block whose four corner samples hit the same plane is filled exactly
(inverse z-depth is affine in pixel coordinates across a plane) and every other block is cast at full
resolution. What this can miss: a surface narrower than the stride that lies entirely between samples
in a block whose corners all see one plane behind it. ``stride=1`` casts every pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Intrinsics

NO_HIT = -1
OUTPUTS = ("depth", "range", "normal", "element", "plane", "face")


@dataclass
class View:
    depth: np.ndarray  # (H, W) float32 z-depth, m; 0 = no hit
    element: np.ndarray  # (H, W) int32 element index, -1 = no hit
    plane: np.ndarray  # (H, W) int32 plane index, -1 = no hit
    range: np.ndarray | None = None  # (H, W) float32 ray length, m; inf = no hit
    normal: np.ndarray | None = None  # (H, W, 3) float32 world-frame normals facing the camera
    face: np.ndarray | None = None  # (H, W) int64 triangle (one of its plane's where filled), -1 = none
    n_rays: int = 0  # rays actually cast

    @property
    def hit(self) -> np.ndarray:
        return self.element != NO_HIT


def _plane_ids(normals: np.ndarray, offsets: np.ndarray, angle_tol: float = 1e-3, dist_tol: float = 1e-3):
    """Group faces by their supporting plane (n, d) with n.x = d, either orientation (a face and its
    back face, or coincident faces of two elements, share one); returns (plane id per face, plane
    normals (P, 3), plane offsets (P,))."""
    big = np.argmax(np.abs(normals), axis=1)
    sign = np.where(normals[np.arange(len(normals)), big] < 0, -1.0, 1.0)
    normals, offsets = normals * sign[:, None], offsets * sign
    key = np.column_stack([np.round(normals / angle_tol), np.round(offsets / dist_tol)]).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return inverse.reshape(-1).astype(np.int32), normals[first], offsets[first]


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
        v = self.vertices[self.faces] - self.origin
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        self.face_normals = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        offsets = np.einsum("ij,ij->i", self.face_normals, v[:, 0])
        self.face_plane, self.plane_normals, self.plane_offsets = _plane_ids(self.face_normals, offsets)
        self._rays: dict = {}

    @property
    def n_planes(self) -> int:
        return len(self.plane_normals)

    def cast(self, origins: np.ndarray, dirs: np.ndarray):
        """Cast rays (Nx3 world origins, Nx3 unit directions). Returns (t, face) with t = inf, face = -1
        where nothing is hit."""
        rays = np.empty((len(dirs), 6), dtype=np.float32)
        rays[:, :3] = np.asarray(origins, dtype=np.float64) - self.origin
        rays[:, 3:] = dirs
        t, face = self._cast_local(rays)
        return t.astype(np.float64), face.astype(np.int64)

    def closest_faces(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest points on the triangles (N, 3 world) to N world points, and the index of each one's
        triangle."""
        import open3d as o3d

        q = o3d.core.Tensor((np.asarray(points, dtype=np.float64) - self.origin).astype(np.float32))
        ans = self._scene.compute_closest_points(q)
        face = ans["primitive_ids"].numpy().astype(np.int64)
        return ans["points"].numpy().astype(np.float64) + self.origin, face

    def closest_points(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest points on the triangles (N, 3 world) to N world points, and those faces' unit
        normals (as triangulated, not turned)."""
        closest, face = self.closest_faces(points)
        return closest, self.face_normals[face]

    def _cast_local(self, rays: np.ndarray):
        import open3d as o3d

        ans = self._scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays)))
        t = ans["t_hit"].numpy()
        face = ans["primitive_ids"].numpy().astype(np.int64)
        face[~np.isfinite(t)] = NO_HIT
        return t, face

    def _camera_rays(self, intr: Intrinsics, stride: int):
        """Cached unit ray directions (camera frame, float32) of the full grid and the coarse grid, and
        the ray-length-per-z factor of each."""
        key = (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy, stride)
        hit = self._rays.get(key)
        if hit is None:
            w, h = intr.width, intr.height
            # coarse samples on every stride-th pixel, one beyond the last block
            us = stride * np.arange((w - 1) // stride + 2, dtype=np.float64)
            vs = stride * np.arange((h - 1) // stride + 2, dtype=np.float64)
            grids = []
            for uu, vv in ((np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)), (us, vs)):
                u, v = np.meshgrid(uu, vv)
                d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)
                norm = np.linalg.norm(d, axis=-1)
                unit = (d / norm[..., None]).reshape(-1, 3).astype(np.float32)
                grids.append((unit, norm.astype(np.float32)))
            if len(self._rays) > 8:
                self._rays.clear()
            hit = self._rays[key] = (grids[0], grids[1], (len(vs), len(us)))
        return hit

    def render(self, intr: Intrinsics, T_wc: np.ndarray, outputs=OUTPUTS, stride: int = 2) -> View:
        """Raycast one view of the pinhole part of ``intr`` at camera-to-world pose ``T_wc``.

        ``outputs``: which of ``OUTPUTS`` to fill beyond depth, element and plane (always computed).
        ``stride``: 1 casts every pixel; 2 (default) casts a coarse grid and refines where planes change.
        """
        h, w = intr.height, intr.width
        (d_full, norm_full), (d_coarse, norm_coarse), (ch, cw) = self._camera_rays(intr, stride)
        R = T_wc[:3, :3].astype(np.float32)
        o_local = (T_wc[:3, 3] - self.origin).astype(np.float32)
        if stride == 1:
            rays = np.empty((len(d_full), 6), dtype=np.float32)
            rays[:, :3] = o_local
            np.matmul(d_full, R.T, out=rays[:, 3:])
            t, face = self._cast_local(rays)
            plane = np.where(face >= 0, self.face_plane[np.maximum(face, 0)], NO_HIT).reshape(h, w)
            depth = (t / norm_full.ravel()).reshape(h, w)
            face = face.reshape(h, w)
            n_rays = len(rays)
        else:
            depth, plane, face, n_rays = self._render_adaptive(intr, R, o_local, d_full, norm_full,
                                                               d_coarse, norm_coarse, ch, cw, stride)
        hit = plane != NO_HIT
        depth = np.where(hit, depth, 0.0).astype(np.float32)
        safe_face = np.maximum(face, 0)
        element = np.where(hit, self.face_element[safe_face], NO_HIT).astype(np.int32)
        view = View(depth, element, plane.astype(np.int32), n_rays=n_rays)
        if "face" in outputs:
            view.face = face
        if "range" in outputs:
            view.range = np.where(hit, depth * norm_full.reshape(h, w), np.inf).astype(np.float32)
        if "normal" in outputs:
            # plane normals turned towards the camera: the camera is on one side of each plane
            facing = (self.plane_normals @ o_local - self.plane_offsets) >= 0
            pn = np.where(facing[:, None], self.plane_normals, -self.plane_normals).astype(np.float32)
            normal = pn[np.maximum(plane, 0)]
            normal[~hit] = 0.0
            view.normal = normal
        return view

    def _render_adaptive(self, intr, R, o_local, d_full, norm_full, d_coarse, norm_coarse, ch, cw, s):
        import cv2

        h, w = intr.height, intr.width
        rays = np.empty((len(d_coarse), 6), dtype=np.float32)
        rays[:, :3] = o_local
        np.matmul(d_coarse, R.T, out=rays[:, 3:])
        t, face = self._cast_local(rays)
        face = face.reshape(ch, cw)
        plane = np.where(face >= 0, self.face_plane[np.maximum(face, 0)], NO_HIT)
        inv_z = np.where(face >= 0, norm_coarse / np.where(np.isfinite(t), t, 1.0).reshape(ch, cw), 0.0)
        # blocks whose four corners see one plane (or all miss) are filled; the rest are cast
        p00 = plane[:-1, :-1]
        uniform = (p00 == plane[1:, :-1]) & (p00 == plane[:-1, 1:]) & (p00 == plane[1:, 1:])
        # inverse depth is affine across a plane: bilinear interpolation of the corners is exact
        M = np.array([[1.0 / s, 0, 0], [0, 1.0 / s, 0]])
        inv_full = cv2.warpAffine(inv_z.astype(np.float32), M, (w, h),
                                  flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_REPLICATE)
        def up(a):  # each block's value on its s x s pixels
            return np.repeat(np.repeat(a, s, axis=0), s, axis=1)[:h, :w]

        plane_full = up(p00.astype(np.int32))
        face_full = up(face[:-1, :-1])
        with np.errstate(divide="ignore"):
            depth = np.where(plane_full >= 0, 1.0 / inv_full, np.float32(0.0))
        idx = np.flatnonzero(up(~uniform))
        if len(idx):
            sub = np.empty((len(idx), 6), dtype=np.float32)
            sub[:, :3] = o_local
            np.matmul(d_full[idx], R.T, out=sub[:, 3:])
            ts, fs = self._cast_local(sub)
            ok = fs >= 0
            face_full.ravel()[idx] = fs
            plane_full.ravel()[idx] = np.where(ok, self.face_plane[np.maximum(fs, 0)], NO_HIT)
            depth.ravel()[idx] = np.where(ok, ts / norm_full.ravel()[idx], 0.0)
        return depth, plane_full, face_full, len(rays) + len(idx)
