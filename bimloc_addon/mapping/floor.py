"""The floor a fixed camera sees: a plane z = Z, or the IFC slabs of its storey, raycast with open3d.

``intersect(origins, dirs)`` returns world points (N, 3), unit floor normals (N, 3) and a hit mask; rays
that never meet the floor (above the horizon, or past every slab with no fallback) are not hits.
"""

from __future__ import annotations

import numpy as np

from ..camera import intersect_rays_plane
from ..errors import GeometryError

FLOOR_CLASSES = ("IfcSlab", "IfcCovering")
MIN_UP = 0.7  # a hit face whose normal has |n_z| below this is a wall or ramp side, not the floor


class PlaneFloor:
    """The horizontal plane z = ``z`` (metres, BIM frame)."""

    def __init__(self, z: float = 0.0):
        self.z = float(z)
        self.description = f"plane z = {self.z:.3f} m"

    def intersect(self, origins, dirs):
        P, t = intersect_rays_plane(origins, dirs, (0.0, 0.0, self.z), (0.0, 0.0, 1.0))
        hit = np.isfinite(t)
        return P, np.broadcast_to([0.0, 0.0, 1.0], P.shape).copy(), hit


class SlabFloor:
    """The upward faces of floor slabs; rays that pass every slab meet ``fallback`` (a PlaneFloor at the
    storey elevation) when given, and count in ``n_fallback``."""

    def __init__(self, vertices, faces, fallback: PlaneFloor | None = None, description: str = "slabs"):
        from ..render.raycast import MeshScene

        self.scene = MeshScene(vertices, faces)
        self.fallback = fallback
        self.description = description
        self.n_fallback = 0

    def intersect(self, origins, dirs):
        origins = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        t, face = self.scene.cast(origins, dirs)
        hit = face >= 0
        normals = np.zeros_like(dirs)
        normals[hit] = self.scene.face_normals[face[hit]]
        normals[hit] *= np.sign(normals[hit, 2:3] + 1e-30)  # the side the camera sees faces up
        hit &= np.abs(normals[:, 2]) >= MIN_UP
        P = origins + np.where(hit, t, np.nan)[:, None] * dirs
        if self.fallback is not None and not hit.all():
            miss = ~hit
            Pf, nf, hf = self.fallback.intersect(origins[miss], dirs[miss])
            P[miss], normals[miss] = Pf, nf
            hit[np.flatnonzero(miss)[hf]] = True
            self.n_fallback += int(hf.sum())
        return P, normals, hit


def floor_from_model(model, camera_position, storey: str | None = None) -> SlabFloor | PlaneFloor:
    """The floor of the storey the camera stands on (highest storey elevation at or below the camera,
    unless ``storey`` names one): its slabs (IfcSlab/IfcCovering faces whose top lies below the camera),
    with the storey elevation as the fallback plane. A storey without slabs gives the plane alone."""
    cz = float(np.asarray(camera_position)[2])
    storeys = model.storeys
    if storey is None and storeys:
        below = [s for s in storeys if s[1] <= cz + 1e-6]
        storey = (below[-1] if below else storeys[0])[0]
    elevation = dict(storeys).get(storey, 0.0) if storeys else 0.0
    fallback = PlaneFloor(elevation)
    fallback.description = f"storey {storey!r} elevation z = {elevation:.3f} m"
    verts, faces, n = [], [], 0
    for m in model.meshes:
        if not m.element.ifc_class.startswith(FLOOR_CLASSES):  # IfcSlabStandardCase too
            continue
        v = (
            m.vertices
            if np.allclose(m.matrix, np.eye(4))
            else m.vertices @ m.matrix[:3, :3].T + m.matrix[:3, 3]
        )
        if v[:, 2].min() >= cz:  # entirely above the camera: a ceiling, never the floor it sees
            continue
        verts.append(v)
        faces.append(m.faces + n)
        n += len(v)
    if not verts:
        fallback.description += " (no slab below the camera in the model)"
        return fallback
    floor = SlabFloor(
        np.vstack(verts),
        np.vstack(faces),
        fallback,
        f"{len(verts)} slab(s) below the camera, fallback {fallback.description}",
    )
    return floor


def load_floor(model_path, camera_position, storey: str | None = None):
    """Load an IFC file's floor elements (slabs, coverings) and build the floor the camera sees."""
    from ..bim.model import DEFAULT_EXCLUDE, load_model, open_ifc

    f = open_ifc(model_path)
    others = {p.is_a() for p in f.by_type("IfcProduct") if not any(p.is_a(c) for c in FLOOR_CLASSES)}
    try:
        model = load_model(
            model_path, exclude_classes=tuple(DEFAULT_EXCLUDE) + tuple(sorted(others)), ifc_file=f
        )
    except GeometryError:  # no slab at all: the storey elevation is all there is
        from ..bim.model import BimModel, list_storeys

        model = BimModel(model_path, f.schema, [], list_storeys(f))
    return floor_from_model(model, camera_position, storey)
