"""Walkable floor plan of one storey of any IFC model: an occupancy grid and its free space.

Grid: square cells of ``cell_m`` metres in the BIM frame's XY plane; cell (row i, col j) has its centre
at ``origin + ((j + 0.5) * cell, (i + 0.5) * cell)``. What a person cannot walk through: every
triangle (walls, columns, furniture, stairs, railings, windows, roofs, ...) whose height range overlaps
the body band ``floor_z + [0.15, 2.0]`` m, projected to the plan; doors are not obstacles (their
openings are cut in the walls, so doorways are passable). Where the walk may go: inside the footprint
(the storey's IfcSpaces, grown by a wall's thickness so doorways connect them, and cut to the floor
slabs when the storey has slabs; else the slabs; else what the walls enclose), at least
``clearance_m`` (0.3 m: doorways of 0.7 m pass) from any obstacle. The floor height comes from the
storey's largest horizontal up-facing slab/covering area near its elevation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import GeometryError, InputError

BODY_BAND_M = (0.15, 2.0)  # above the floor: what a walking person's body sweeps
NOT_OBSTACLES = ("IfcDoor", "IfcSpace", "IfcOpeningElement", "IfcSite", "IfcAnnotation")
FLOOR_CLASSES = ("IfcSlab", "IfcCovering", "IfcFooting")
SPACE_GROW_M = 0.45  # spaces stop at wall faces: grow them across a wall so doorways join rooms


@dataclass
class FloorPlan:
    storey: str
    elevation_m: float  # the IFC's storey elevation
    floor_z: float  # walking surface, m (BIM frame)
    ceiling_z: float | None  # underside of the slab above, m, when found
    origin: np.ndarray  # (2,) XY of the grid's lower-left corner, m
    cell_m: float
    occupied: np.ndarray  # (H, W) bool: obstacle in the body band
    footprint: np.ndarray  # (H, W) bool: inside the storey
    slab: np.ndarray  # (H, W) bool: a floor slab/covering under the cell
    clearance: np.ndarray  # (H, W) float: distance to the nearest obstacle cell, m
    free: np.ndarray  # (H, W) bool: walkable (largest connected region only)
    footprint_source: str  # "IfcSpace", "slabs" or "enclosed by walls"
    spaces: list[dict] = field(default_factory=list)  # {"name", "guid", "mask" (H,W) bool}

    def to_cell(self, xy) -> tuple[np.ndarray, np.ndarray]:
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        j = np.floor((xy[:, 0] - self.origin[0]) / self.cell_m).astype(int)
        i = np.floor((xy[:, 1] - self.origin[1]) / self.cell_m).astype(int)
        return i, j

    def to_xy(self, i, j) -> np.ndarray:
        i, j = np.asarray(i, dtype=np.float64), np.asarray(j, dtype=np.float64)
        return np.column_stack(
            [self.origin[0] + (j + 0.5) * self.cell_m, self.origin[1] + (i + 0.5) * self.cell_m]
        )

    def clearance_at(self, xy) -> np.ndarray:
        """Distance (m) from each XY point to the nearest obstacle; 0 outside the grid."""
        i, j = self.to_cell(xy)
        ok = (i >= 0) & (j >= 0) & (i < self.free.shape[0]) & (j < self.free.shape[1])
        out = np.zeros(len(i))
        out[ok] = self.clearance[i[ok], j[ok]]
        return out

    def is_free(self, xy) -> np.ndarray:
        i, j = self.to_cell(xy)
        ok = (i >= 0) & (j >= 0) & (i < self.free.shape[0]) & (j < self.free.shape[1])
        out = np.zeros(len(i), dtype=bool)
        out[ok] = self.free[i[ok], j[ok]]
        return out

    @property
    def free_area_m2(self) -> float:
        return float(self.free.sum()) * self.cell_m**2


def storey_names(model) -> list[tuple[str, float]]:
    """(name, elevation m) of the storeys that hold triangulated elements, by elevation; names as
    ``Element.storey`` spells them."""
    elev = {
        n.name: (n.elevation or 0.0) for n in model.spatial.values() if n.ifc_class == "IfcBuildingStorey"
    }
    used = {m.element.storey for m in model.meshes if m.element.storey is not None}
    return sorted(((n, float(elev.get(n, 0.0))) for n in used), key=lambda s: s[1])


def resolve_storey(model, name: str | None) -> list[tuple[str, float]]:
    """The storeys to consider: all of them, or the one ``name`` picks (exact, case-insensitive, or a
    0-based index into the storeys by elevation)."""
    storeys = storey_names(model)
    if not storeys:
        raise GeometryError(f"{model.path}: no building storey holds any element with geometry")
    if name is None:
        return storeys
    for test in (
        lambda s: s == name,
        lambda s: s.lower() == name.lower(),
        lambda s: name.lower() in s.lower(),
    ):
        hit = [s for s in storeys if test(s[0])]
        if len(hit) == 1:
            return hit
    if name.lstrip("-").isdigit() and -len(storeys) <= int(name) < len(storeys):
        return [storeys[int(name)]]
    raise InputError(f"{model.path}: no storey {name!r}; storeys: {[s[0] for s in storeys]}")


def _triangles(model, classes_ok):
    """World triangles (M,3,3) and element class per triangle for meshes whose class passes."""
    tris, cls, guid = [], [], []
    for m in model.meshes:
        c = m.element.ifc_class
        if not classes_ok(c):
            continue
        t = m.world_vertices()[m.faces]
        tris.append(t)
        cls += [c] * len(t)
        guid += [m.element.guid] * len(t)
    if not tris:
        return np.zeros((0, 3, 3)), np.array([], dtype=object), np.array([], dtype=object)
    return np.concatenate(tris), np.array(cls, dtype=object), np.array(guid, dtype=object)


def _normals_z(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    return n[:, 2] / np.maximum(area2, 1e-12), area2 / 2


def _raster(tri_xy: np.ndarray, shape, origin, cell: float, fill: bool = True) -> np.ndarray:
    """(H, W) bool: cells touched by the triangles' projections (edges drawn, interiors filled)."""
    import cv2

    img = np.zeros(shape, dtype=np.uint8)
    if len(tri_xy) == 0:
        return img.astype(bool)
    shift = 4
    pts = np.rint((tri_xy - origin) / cell * (1 << shift) - 0.5 * (1 << shift)).astype(np.int32)
    polys = list(pts.reshape(-1, 3, 2))
    if fill:  # one call per triangle: fillPoly with many contours fills their overlaps even-odd
        for p in polys:
            cv2.fillConvexPoly(img, p, 1, lineType=cv2.LINE_8, shift=shift)
    cv2.polylines(img, polys, True, 1, lineType=cv2.LINE_8, shift=shift)
    return img.astype(bool)


def floor_height(model, storey: str, elevation: float) -> tuple[float, float | None]:
    """(floor z, ceiling z or None): the up-facing slab/covering level with the most area within 1.2 m
    of the storey elevation, and the lowest down-facing slab level 2.0-4.5 m above that floor."""
    tri, cls, _ = _triangles(model, lambda c: c in FLOOR_CLASSES)
    if len(tri) == 0:
        return elevation, None
    nz, area = _normals_z(tri)
    z = tri[:, :, 2].mean(1)
    up = (nz > 0.95) & (np.abs(z - elevation) < 1.2)
    floor = elevation
    if up.any():
        bins = np.round(z[up] / 0.05).astype(int)
        u, inv = np.unique(bins, return_inverse=True)
        floor = float(np.median(z[up][inv == np.argmax(np.bincount(inv, weights=area[up]))]))
    down = (nz < -0.95) & (z > floor + 2.0) & (z < floor + 4.5)
    ceiling = None
    if down.any():
        bins = np.round(z[down] / 0.05).astype(int)
        u, inv = np.unique(bins, return_inverse=True)
        w = np.bincount(inv, weights=area[down])
        big = w >= 0.2 * w.max()
        ceiling = float(u[big].min() * 0.05)
    return floor, ceiling


def floor_plan(
    model, storey: str, elevation: float, cell_m: float = 0.05, clearance_m: float = 0.3, space_model=None
) -> FloorPlan:
    """The walkable plan of ``storey`` (see the module docstring). ``space_model``: a model loaded with
    IfcSpace included (defaults to ``model``); its spaces on this storey make the footprint."""
    from scipy import ndimage

    floor, ceiling = floor_height(model, storey, elevation)
    band = (floor + BODY_BAND_M[0], floor + BODY_BAND_M[1])
    origin, shape = _grid(model, cell_m)
    tri, cls, _ = _triangles(model, lambda c: c not in NOT_OBSTACLES)
    zmin, zmax = tri[:, :, 2].min(1), tri[:, :, 2].max(1)
    in_band = (zmax > band[0]) & (zmin < band[1])
    occupied = _raster(tri[in_band][:, :, :2], shape, origin, cell_m)
    slab = _floor_slabs(tri, cls, floor, shape, origin, cell_m)
    src = space_model if space_model is not None else model
    spaces = _storey_spaces(src, storey, band, shape, origin, cell_m)
    footprint, source = _footprint(spaces, slab, occupied, cell_m)
    clearance = ndimage.distance_transform_edt(~occupied) * cell_m
    walk = footprint & (clearance >= clearance_m)
    lab, n = ndimage.label(walk, structure=np.ones((3, 3)))
    if n == 0:
        raise GeometryError(
            f"{model.path}: storey {storey!r} has no walkable space ({clearance_m} m from walls, inside "
            f"the {source} footprint)"
        )
    sizes = np.bincount(lab.ravel())[1:]
    free = lab == (1 + int(np.argmax(sizes)))
    return FloorPlan(
        storey,
        elevation,
        floor,
        ceiling,
        origin,
        cell_m,
        occupied,
        footprint,
        slab,
        clearance,
        free,
        source,
        spaces,
    )


def _grid(model, cell_m: float):
    """(xy origin in m, (rows, cols)) of a grid over the model's plan with a 1 m margin; GeometryError
    past 25 million cells."""
    lo, hi = model.world_bounds()
    origin = np.floor(lo[:2] / cell_m) * cell_m - 1.0
    shape = (
        int(np.ceil((hi[1] - origin[1] + 1.0) / cell_m)),
        int(np.ceil((hi[0] - origin[0] + 1.0) / cell_m)),
    )
    if shape[0] * shape[1] > 25_000_000:
        raise GeometryError(f"{model.path}: the model spans {hi - lo} m, too large for a walk grid")
    return origin, shape


def _floor_slabs(tri, cls, floor: float, shape, origin, cell_m: float) -> np.ndarray:
    """Cells under the upward faces of floor slabs within 0.35 m of the walking surface ``floor`` (m)."""
    is_floor = np.isin(cls, FLOOR_CLASSES)
    nz, _ = _normals_z(tri) if len(tri) else (np.zeros(0), None)
    zc = tri[:, :, 2].mean(1)
    slab_up = is_floor & (nz > 0.95) & (np.abs(zc - floor) < 0.35)
    return _raster(tri[slab_up][:, :, :2], shape, origin, cell_m)


def _storey_spaces(src, storey: str, band, shape, origin, cell_m: float) -> list[dict]:
    """The IfcSpaces of ``storey`` in ``src`` that reach into the body ``band`` (z, m): name, guid, mask."""
    spaces = []
    for m in src.meshes:
        if m.element.ifc_class != "IfcSpace" or m.element.storey != storey:
            continue
        t = m.world_vertices()[m.faces]
        if t[:, :, 2].min() > band[1] or t[:, :, 2].max() < band[0]:
            continue
        spaces.append(
            {
                "name": m.element.name,
                "guid": m.element.guid,
                "mask": _raster(t[:, :, :2], shape, origin, cell_m),
            }
        )
    return spaces


def _footprint(spaces, slab, occupied, cell_m: float):
    """(footprint mask, its source): the spaces grown by SPACE_GROW_M (within the slabs, if any), else
    the closed slabs, else what the walls enclose."""
    from scipy import ndimage

    disk = _disk(int(round(SPACE_GROW_M / cell_m)))
    if spaces:
        footprint = ndimage.binary_dilation(np.any([s["mask"] for s in spaces], axis=0), disk)
        if slab.any():
            footprint &= ndimage.binary_dilation(slab, disk)
        return footprint, "IfcSpace"
    if slab.any():
        return ndimage.binary_closing(slab, _disk(int(round(0.2 / cell_m)))), "slabs"
    # what the walls enclose: close door gaps, fill the inside
    closed = ndimage.binary_closing(occupied, _disk(int(round(0.6 / cell_m))))
    return ndimage.binary_fill_holes(closed) & ~closed, "enclosed by walls"


def _disk(r: int) -> np.ndarray:
    r = max(int(r), 1)
    y, x = np.mgrid[-r : r + 1, -r : r + 1]
    return x * x + y * y <= r * r
