"""Engine-side description of a synthetic building: products made of axis-aligned boxes.

Coordinates are metres in the BIM frame (Z up). A ``Part`` becomes one IFC product; its ``kind`` picks
the render material (wall, floor, ceiling, door, window, column, stair, marker, ...).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..meshes import box_mesh  # noqa: F401  (re-exported: synth builds its world from boxes)

Box = tuple[tuple[float, float, float], tuple[float, float, float]]  # (min corner, max corner), metres


@dataclass
class Part:
    ifc_class: str
    name: str
    storey: int  # index into World.storeys
    kind: str  # render material kind
    boxes: list[Box]
    openings: list[Box] = field(default_factory=list)  # voids cut from this part (IfcOpeningElement)
    predefined_type: str | None = None
    guid: str = ""  # set when written

    @property
    def origin(self) -> np.ndarray:
        """Placement origin: the minimum corner over the part's boxes."""
        return np.min([b[0] for b in self.boxes], axis=0)


@dataclass
class World:
    name: str
    storeys: list[tuple[str, float]]  # (name, elevation m)
    parts: list[Part] = field(default_factory=list)

    def add(self, *args, **kwargs) -> Part:
        p = Part(*args, **kwargs)
        self.parts.append(p)
        return p


def cylinder_mesh(center_xy, z0: float, z1: float, r0: float, r1: float, segments: int = 24):
    """A closed (truncated) cone along Z: radius r0 at z0, r1 at z1 (r1 = 0 gives a cone)."""
    a = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    c = np.column_stack([np.cos(a), np.sin(a)])
    bottom = np.column_stack(
        [center_xy[0] + r0 * c[:, 0], center_xy[1] + r0 * c[:, 1], np.full(segments, z0)]
    )
    top = np.column_stack([center_xy[0] + r1 * c[:, 0], center_xy[1] + r1 * c[:, 1], np.full(segments, z1)])
    v = np.vstack([bottom, top, [[center_xy[0], center_xy[1], z0], [center_xy[0], center_xy[1], z1]]])
    n, cb, ct = segments, 2 * segments, 2 * segments + 1
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, n + j], [i, n + j, n + i], [cb, j, i], [ct, n + i, n + j]]
    return v, np.asarray(faces, dtype=np.int32)


def merge_meshes(meshes) -> tuple[np.ndarray, np.ndarray]:
    verts, faces, n = [], [], 0
    for v, f in meshes:
        verts.append(v)
        faces.append(f + n)
        n += len(v)
    return np.vstack(verts), np.vstack(faces).astype(np.int32)
