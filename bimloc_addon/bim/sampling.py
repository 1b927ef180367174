"""BIM → localization map: points sampled on the model's surfaces, storey by storey, with outward normals
and the index of the element each point lies on. BIM frame, metres, float64.

Density. ``DEFAULT_DENSITY_PTS_PER_M2 = 100`` — one point per 10 cm × 10 cm. Indoor LiDAR scans are
voxel-downsampled to 5–20 cm before point-to-plane ICP; the map needs a plane under each scan point, not
one map point per scan point, and 10 cm spacing with exact normals gives that on every surface at least
~30 cm wide while a 30 m × 20 m storey (≈ 4,000 m² of surface) stays near 0.4 M points. Ask for 400
(5 cm) for scans kept at 5 cm.

Sampling is systematic in area: the triangles' areas times the density are laid end to end and a point
drawn at every integer (one random phase), so each triangle gets ⌊ρA⌋ or ⌈ρA⌉ points and the density holds
on every face, not just on average; inside a triangle points are uniform.

Thin elements and ghost planes. A wall or slab has two faces a thickness apart. The map keeps both, each
with its normal pointing OUT of its element (element meshes are oriented by their signed volume), so the
two faces of a wall have opposite normals. A sensor in a room only sees faces whose outward normal points
towards it; consumers must therefore orient scan normals towards the sensor (``orient_normals_towards``)
and pair a scan point only with map points whose normals agree (``compatible_neighbours``, default 45°),
which never pairs it with the far face of a wall. Faces pressed against another element (a wall's
bottom on a slab, contact faces between a door and its lining) are invisible from anywhere; they are
dropped when ``drop_hidden`` is on (``hidden_samples``: another surface within ``CONTACT_GAP_M`` in
front, or the sample lies inside another closed element).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import GeometryError, InputError
from ..progress import CancelFn, ProgressFn, check_cancel, no_progress
from .model import BimModel

DEFAULT_DENSITY_PTS_PER_M2 = 100.0
CONTACT_GAP_M = 0.01  # a face with another surface this close in front of it is hidden
DEFAULT_MAX_NORMAL_ANGLE_DEG = 45.0


@dataclass
class BimMap:
    """Sampled points and the storey's triangles, sharing one element index (into ``elements``)."""

    points: np.ndarray  # (N, 3) float64, BIM frame, m
    normals: np.ndarray  # (N, 3) float64 unit, pointing out of the element
    element: np.ndarray  # (N,) int32 index into elements
    elements: list[dict]  # index -> {"index", "guid", "ifc_class", "name", "storey"}
    mesh_vertices: np.ndarray  # (V, 3) float64
    mesh_faces: np.ndarray  # (F, 3) int32, wound so that normals point out of the element
    face_element: np.ndarray  # (F,) int32 index into elements
    density_pts_per_m2: float = DEFAULT_DENSITY_PTS_PER_M2
    storey: str | None = None
    source: str = ""
    info: dict = field(default_factory=dict)


def triangle_normals_areas(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (right-hand rule on the winding; zero for degenerate triangles) and areas (m²)."""
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    cross = np.cross(v1 - v0, v2 - v0)
    norm = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return normals, 0.5 * norm


def orient_outward(vertices: np.ndarray, faces: np.ndarray, face_element: np.ndarray) -> np.ndarray:
    """Faces re-wound so each element's enclosed signed volume is positive (normals out of the element).

    For an element whose mesh is not closed the sign of the volume is still that of its larger side."""
    c = vertices.mean(axis=0)
    v0, v1, v2 = (vertices[faces[:, k]] - c for k in range(3))
    vol = np.einsum("ij,ij->i", v0, np.cross(v1, v2)) / 6.0
    per_element = np.bincount(face_element, weights=vol, minlength=int(face_element.max()) + 1)
    flip = per_element[face_element] < 0
    out = faces.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


def sample_triangles(vertices: np.ndarray, faces: np.ndarray, density_pts_per_m2: float,
                     rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Systematic area-weighted samples: (points (N, 3), triangle index per point (N,))."""
    if density_pts_per_m2 <= 0:
        raise InputError(f"density must be positive, got {density_pts_per_m2} points per m²")
    _, areas = triangle_normals_areas(vertices, faces)
    cum = np.cumsum(areas * density_pts_per_m2)
    if not len(cum) or cum[-1] < 1.0:
        return np.empty((0, 3)), np.empty(0, dtype=np.int64)
    marks = rng.uniform() + np.arange(int(np.floor(cum[-1] - 1e-12)))
    marks = marks[marks < cum[-1]]
    tri = np.searchsorted(cum, marks, side="right")
    r1, r2 = np.sqrt(rng.uniform(size=len(tri))), rng.uniform(size=len(tri))
    v0, v1, v2 = (vertices[faces[tri, k]] for k in range(3))
    pts = (1 - r1)[:, None] * v0 + (r1 * (1 - r2))[:, None] * v1 + (r1 * r2)[:, None] * v2
    return pts, tri


def closed_elements(faces: np.ndarray, face_element: np.ndarray) -> np.ndarray:
    """Per element index: True when its triangles close up (every edge used by exactly two faces)."""
    n_el = int(face_element.max()) + 1
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    owner = np.tile(face_element, 3)
    keys, counts = np.unique(np.column_stack([owner, edges]), axis=0, return_counts=True)
    open_el = np.zeros(n_el, dtype=bool)
    open_el[keys[counts != 2, 0]] = True
    return ~open_el


def hidden_samples(vertices, faces, face_element, points, normals,
                   gap_m: float = CONTACT_GAP_M) -> np.ndarray:
    """True for samples no sensor can see: another surface within ``gap_m`` in front of the face (contact
    faces), or the first surface along the outward normal is the back of a closed element (the sample lies
    inside another element's solid, as where walls run into slabs)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    centre = vertices.mean(axis=0)  # float32 raycasting: work near the origin for site coordinates
    scene.add_triangles(o3d.core.Tensor((vertices - centre).astype(np.float32)),
                        o3d.core.Tensor(faces.astype(np.uint32)))
    rays = np.hstack([points - centre + normals * 1e-4, normals]).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t_hit, tri = hit["t_hit"].numpy(), hit["primitive_ids"].numpy().astype(np.int64)
    found = np.isfinite(t_hit)
    face_normals, _ = triangle_normals_areas(vertices, faces)
    closed = closed_elements(faces, face_element)
    safe = np.where(found, tri, 0)
    facing_away = np.einsum("ij,ij->i", face_normals[safe], normals) > 0
    exits_solid = found & closed[face_element[safe]] & facing_away
    return (found & (t_hit < gap_m)) | exits_solid


def _is_class(schema: str, ifc_class: str, bases: set[str]) -> bool:
    """Is ``ifc_class`` one of ``bases`` or a subclass (by the IFC schema)?"""
    if ifc_class in bases:
        return True
    try:
        import ifcopenshell.ifcopenshell_wrapper as w

        decl = w.schema_by_name(schema).declaration_by_name(ifc_class)
        while decl is not None:
            if decl.name() in bases:
                return True
            decl = decl.supertype()
    except Exception:  # unknown schema or class: only the exact names match
        pass
    return False


def build_map(model: BimModel, storey: str | None = None,
              density_pts_per_m2: float = DEFAULT_DENSITY_PTS_PER_M2, exclude_classes=(), seed: int = 0,
              drop_hidden: bool = True,
              progress: ProgressFn = no_progress, cancelled: CancelFn | None = None) -> BimMap:
    """Sample the model (one storey, by name or GlobalId, or all storeys) storey by storey."""
    storey_names = [s for s, _ in model.storeys]
    if storey is not None:
        by_guid = {n.guid: n.name for n in model.spatial.values() if n.ifc_class == "IfcBuildingStorey"}
        storey = by_guid.get(storey, storey)
        if storey not in storey_names:
            raise InputError(f"{model.path}: no storey {storey!r} (storeys: {storey_names})")
    exclude = set(exclude_classes or ())
    meshes = [m for m in model.meshes if (storey is None or m.element.storey == storey)
              and not (exclude and _is_class(model.schema, m.element.ifc_class, exclude))]
    if not meshes:
        where = (f" on storey {storey!r}" if storey else "") + \
            (f" after excluding {sorted(exclude)}" if exclude else "")
        raise GeometryError(f"{model.path}: no elements to sample{where}")
    elements = [{"index": i, "guid": m.element.guid, "ifc_class": m.element.ifc_class, "name": m.element.name,
                 "storey": m.element.storey} for i, m in enumerate(meshes)]
    groups: dict[str | None, list[int]] = {}
    for i, m in enumerate(meshes):
        groups.setdefault(m.element.storey, []).append(i)
    rng = np.random.default_rng(seed)
    verts, faces, face_el, pts, nrm, pel = [], [], [], [], [], []
    n_verts, n_dropped = 0, 0
    for k, (name, idx) in enumerate(groups.items()):
        check_cancel(cancelled)
        progress(k, len(groups), f"sampling storey {name}")
        v = np.vstack([meshes[i].world_vertices() for i in idx])
        offsets = np.cumsum([0] + [len(meshes[i].vertices) for i in idx[:-1]])
        f = np.vstack([meshes[i].faces + o for i, o in zip(idx, offsets, strict=True)]).astype(np.int32)
        fe = np.concatenate([np.full(len(meshes[i].faces), i, dtype=np.int32) for i in idx])
        f = orient_outward(v, f, fe)
        normals, _ = triangle_normals_areas(v, f)
        p, tri = sample_triangles(v, f, density_pts_per_m2, rng)
        n = normals[tri]
        if drop_hidden and len(p):
            hidden = hidden_samples(v, f, fe, p, n)
            n_dropped += int(hidden.sum())
            p, n, tri = p[~hidden], n[~hidden], tri[~hidden]
        verts.append(v)
        faces.append(f + n_verts)
        face_el.append(fe)
        pts.append(p)
        nrm.append(n)
        pel.append(fe[tri])
        n_verts += len(v)
    progress(len(groups), len(groups), "sampled")
    return BimMap(np.vstack(pts), np.vstack(nrm), np.concatenate(pel).astype(np.int32), elements,
                  np.vstack(verts), np.vstack(faces), np.concatenate(face_el), float(density_pts_per_m2),
                  storey, str(model.path),
                  {"storeys": [s for s in groups if s is not None], "points_dropped_hidden": n_dropped,
                   "storey_elevations": {n: float(z) for n, z in model.storeys
                                         if n in groups and z is not None},
                   "excluded_classes": sorted(exclude), "seed": seed})


def orient_normals_towards(points: np.ndarray, normals: np.ndarray, sensor_xyz) -> np.ndarray:
    """Scan normals flipped where needed to point towards the sensor (the side a surface is seen from)."""
    to_sensor = np.asarray(sensor_xyz, dtype=np.float64) - points
    flip = np.einsum("ij,ij->i", normals, to_sensor) < 0
    out = np.array(normals, dtype=np.float64)
    out[flip] *= -1
    return out


def compatible_neighbours(map_points: np.ndarray, map_normals: np.ndarray, points: np.ndarray,
                          normals: np.ndarray, max_distance_m: float,
                          max_angle_deg: float = DEFAULT_MAX_NORMAL_ANGLE_DEG, tree=None,
                          max_candidates: int = 4096) -> np.ndarray:
    """For each query point (normal oriented towards its sensor), the index of the nearest map point
    within ``max_distance_m`` whose normal is within ``max_angle_deg``; -1 where there is none.

    This is the correspondence rule for ICP against a BIM map: it never pairs a point with the far face
    of a thin element (opposite normal) even when that face is nearer. Candidates are searched nearest
    first, 8 then 8× more for the points still unmatched, up to ``max_candidates``. Pass a scipy
    ``cKDTree`` of ``map_points`` to reuse it."""
    from scipy.spatial import cKDTree

    tree = tree if tree is not None else cKDTree(map_points)
    cos_min = np.cos(np.radians(max_angle_deg))
    out = np.full(len(points), -1, dtype=np.int64)
    todo = np.arange(len(points))
    k = 8
    while len(todo):
        k = min(k, len(map_points))
        dist, idx = tree.query(points[todo], k=k, distance_upper_bound=max_distance_m)
        dist, idx = dist.reshape(len(todo), k), idx.reshape(len(todo), k)
        valid = idx < len(map_points)
        safe = np.where(valid, idx, 0)
        ok = valid & (np.einsum("ijk,ik->ij", map_normals[safe], normals[todo]) >= cos_min)
        first = np.argmax(ok, axis=1)
        rows = np.arange(len(todo))
        hit = ok[rows, first]
        out[todo[hit]] = idx[rows[hit], first[hit]]
        # Unmatched rows whose k-th neighbour is still within range may find a compatible one further out.
        more = ~hit & valid[:, -1]
        if k >= min(max_candidates, len(map_points)) or not more.any():
            break
        todo, k = todo[more], k * 8
    return out


def make_map(ifc, out, storey=None, density=DEFAULT_DENSITY_PTS_PER_M2, exclude=(), keep_hidden=False, seed=0,
             progress=None, cancelled=None) -> dict:
    """Load, sample and write a map (``bim-map``); returns a summary (counts, paths, failures)."""
    from .mapfile import sidecar_paths, write_map
    from .model import DEFAULT_EXCLUDE, load_model

    sidecar_paths(out)  # a wrong suffix is refused before the work
    progress = progress or no_progress
    model = load_model(ifc, exclude_classes=tuple(DEFAULT_EXCLUDE) + tuple(exclude),
                       storeys=[storey] if storey else None, progress=progress, cancelled=cancelled)
    bim_map = build_map(model, storey, density, exclude, seed, not keep_hidden, progress, cancelled)
    ply, elements, mesh = write_map(out, bim_map)
    return {"points": len(bim_map.points), "elements": len(bim_map.elements),
            "triangles": len(bim_map.mesh_faces), "storeys": bim_map.info["storeys"],
            "points_dropped_hidden": bim_map.info["points_dropped_hidden"],
            "failures": model.failures, "files": [str(ply), str(elements), str(mesh)]}
