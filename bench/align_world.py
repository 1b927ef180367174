"""Test world for global alignment: a walk through a real IFC model scanned by raycasting, with furniture
the BIM does not have and the floor missing from the cloud, moved to an unknown SLAM frame.

The sensor (an omnidirectional RGB-D/LiDAR rig, 1.4 m above the floor) stops every ``step_m`` along a path
through the walkable part of one storey (indoors: floor below and ceiling above; at least ``clearance_m``
from every wall); each stop casts a spherical pattern of rays against the IFC mesh (doors removed: they
stand open) plus clutter boxes, keeps hits within ``max_range_m`` with 1 cm range noise and drops the
floor. BIM frame, metres, Z up. Used by bench/bench_align.py and tests/test_align_global.py.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from bimloc_addon.align import transform_points
from bimloc_addon.meshes import box_mesh
from bimloc_addon.transforms import make_pose, rotvec_to_matrix

OPEN_CLASSES = ("IfcDoor", "IfcSpace", "IfcOpeningElement")  # not in the scanned scene (doors stand open)
CELL_M = 0.2


@dataclass
class Building:
    name: str
    vertices: np.ndarray  # (V, 3) BIM frame
    faces: np.ndarray  # (F, 3)
    face_class: np.ndarray  # (F,) IFC class per face
    storeys: list  # (name, elevation m)
    # storey index -> walkable(...); kept on the building, not in a module dict keyed by id(): a freed
    # building's id is reused by the next, which then walked the previous model's floor plan
    walkable_cache: dict = field(default_factory=dict, repr=False, compare=False)


@dataclass
class Walk:
    points: np.ndarray  # (N, 3) scan points, BIM frame
    sensor: np.ndarray  # (M, 3) sensor positions along the path, BIM frame
    floor_z: float
    storey: str
    n_clutter: int


def building_from_model(model, name: str) -> Building:
    v, f, owner = model.combined()
    cls = {m.element.index: m.element.ifc_class for m in model.meshes}
    return Building(name, v, f, np.array([cls[int(i)] for i in owner]), list(model.storeys))


def _scene(vertices, faces, centre):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((vertices - centre).astype(np.float32)),
                        o3d.core.Tensor(np.asarray(faces, dtype=np.uint32)))
    return scene


def _cast(scene, origins, dirs):
    import open3d as o3d

    rays = np.hstack([origins, dirs]).astype(np.float32)
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    return ans["t_hit"].numpy(), ans["primitive_normals"].numpy()


def walkable(b: Building, elevation: float, clearance_m: float = 0.4):
    """(mask (H, W) bool, origin xy, floor z) of the cells on the storey at ``elevation`` a person can
    stand in."""
    keep = ~np.isin(b.face_class, OPEN_CLASSES)
    v, f = b.vertices, b.faces[keep]
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = 0.5 * (lo + hi)
    scene = _scene(v, f, centre)
    xs = np.arange(lo[0], hi[0], CELL_M) + CELL_M / 2
    ys = np.arange(lo[1], hi[1], CELL_M) + CELL_M / 2
    gx, gy = np.meshgrid(xs, ys)
    n = gx.size
    o = np.column_stack([gx.ravel(), gy.ravel(), np.full(n, elevation + 1.2)]) - centre
    down, _ = _cast(scene, o, np.tile([0, 0, -1.0], (n, 1)))
    up, _ = _cast(scene, o, np.tile([0, 0, 1.0], (n, 1)))
    around = np.zeros(n, int)  # no roof (a model of walls and a slab): enclosed by walls counts as indoors
    for a in np.radians(np.arange(0, 360, 45.0)):
        t, _ = _cast(scene, o, np.tile([np.cos(a), np.sin(a), 0.0], (n, 1)))
        around += t < 20.0
    indoor = (down < 1.6) & ((up < 5.0) | (around >= 7))
    floor_z = float(np.median(elevation + 1.2 - down[indoor])) if indoor.any() else elevation
    # Obstacles: any surface between 0.2 m and 1.9 m above the floor, in plan (horizontal rays).
    blocked = np.zeros(n, bool)
    for h in (0.3, 1.0, 1.8):
        oh = o.copy()
        oh[:, 2] = floor_z + h - centre[2]
        for a in np.radians(np.arange(0, 360, 22.5)):
            t, _ = _cast(scene, oh, np.tile([np.cos(a), np.sin(a), 0.0], (n, 1)))
            blocked |= t < clearance_m
    mask = (indoor & ~blocked & (np.abs(elevation + 1.2 - down - floor_z) < 0.3)).reshape(gx.shape)
    return mask, np.array([xs[0], ys[0]]), floor_z


def _bfs(mask, start):
    H, W = mask.shape
    dist = np.full(mask.shape, -1, int)
    parent = {}
    dist[start] = 0
    q = deque([start])
    while q:
        i, j = q.popleft()
        for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
            a, c = i + di, j + dj
            if 0 <= a < H and 0 <= c < W and mask[a, c] and dist[a, c] < 0:
                dist[a, c] = dist[i, j] + 1
                parent[(a, c)] = (i, j)
                q.append((a, c))
    return dist, parent


def walk_path(mask, rng, legs: int = 3, max_len_m: float = 60.0):
    """Cells (row, col) of a walk through the largest walkable component: ``legs`` shortest paths
    between random far-apart cells."""
    import cv2

    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n < 2:
        raise ValueError("no walkable cells")
    sizes = np.bincount(lab.ravel())[1:]
    comp = lab == 1 + int(np.argmax(sizes))
    cells = np.argwhere(comp)
    cur = tuple(cells[rng.integers(len(cells))])
    path = [cur]
    for _ in range(legs):
        dist, parent = _bfs(comp, cur)
        far = np.argwhere(dist >= 0.5 * dist.max())
        goal = tuple(far[rng.integers(len(far))])
        leg = [goal]
        while leg[-1] != cur:
            leg.append(parent[leg[-1]])
        path += leg[::-1][1:]
        cur = goal
        if len(path) * CELL_M > max_len_m:
            break
    return np.array(path[: int(max_len_m / CELL_M)]), comp


def clutter_boxes(comp, origin, floor_z, path_cells, rng, per_m2: float = 1 / 6.0):
    """Furniture: random boxes on walkable cells at least 0.7 m from the path (mesh vertices, faces)."""
    import cv2

    on_path = np.zeros(comp.shape, np.uint8)
    on_path[path_cells[:, 0], path_cells[:, 1]] = 1
    far = cv2.distanceTransform(1 - on_path, cv2.DIST_L2, 5) * CELL_M > 0.9
    cand = np.argwhere(comp & far)
    n = int(comp.sum() * CELL_M ** 2 * per_m2)
    verts, faces, k = [], [], 0
    for r, c in cand[rng.choice(len(cand), min(n, len(cand)), replace=False)] if len(cand) else []:
        cx, cy = origin[0] + c * CELL_M, origin[1] + r * CELL_M
        w, d, h = rng.uniform(0.4, 1.4), rng.uniform(0.4, 1.0), rng.uniform(0.4, 2.0)
        v, f = box_mesh((-w / 2, -d / 2, 0), (w / 2, d / 2, h))
        a = rng.uniform(0, np.pi)
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        verts.append(v @ Rz.T + [cx, cy, floor_z])
        faces.append(f + k)
        k += len(v)
    if not verts:
        return np.empty((0, 3)), np.empty((0, 3), int), 0
    return np.vstack(verts), np.vstack(faces), len(verts)


def scan_walk(b: Building, rng, storey: int | None = None, step_m: float = 0.6, az_step_deg: float = 2.0,
              el_step_deg: float = 3.0, max_range_m: float = 10.0, noise_m: float = 0.01,
              max_len_m: float = 50.0, furniture: bool = True) -> Walk:
    """A walk on one storey (random among the walkable ones when ``storey`` is None) scanned by raycasting."""
    options = []
    cache = b.walkable_cache
    for k, (name, elev) in enumerate(b.storeys):
        if storey is not None and k != storey:
            continue
        if k not in cache:
            cache[k] = walkable(b, elev)
        mask, origin, floor_z = cache[k]
        if mask.sum() * CELL_M ** 2 >= 6.0:
            options.append((name, mask, origin, floor_z))
    if not options:
        raise ValueError(f"{b.name}: no walkable storey")
    name, mask, origin, floor_z = options[rng.integers(len(options))]
    cells, comp = walk_path(mask, rng, max_len_m=max_len_m)
    xy = origin + cells[:, ::-1] * CELL_M
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    stops = np.arange(0, s[-1] + 1e-9, step_m)
    sensor = np.column_stack([np.interp(stops, s, xy[:, 0]), np.interp(stops, s, xy[:, 1]),
                              np.full(len(stops), floor_z + 1.4)])
    keep = ~np.isin(b.face_class, OPEN_CLASSES)
    v, f = b.vertices, b.faces[keep]
    n_clutter = 0
    if furniture:
        cv, cf, n_clutter = clutter_boxes(comp, origin, floor_z, cells, rng)
        if n_clutter:
            f = np.vstack([f, cf + len(v)])
            v = np.vstack([v, cv])
    centre = sensor.mean(axis=0)
    scene = _scene(v, f, centre)
    az, el = np.meshgrid(np.radians(np.arange(0, 360, az_step_deg)),
                         np.radians(np.arange(-50, 70, el_step_deg)))
    dirs = np.column_stack([(np.cos(el) * np.cos(az)).ravel(), (np.cos(el) * np.sin(az)).ravel(),
                            np.sin(el).ravel()])
    pts = []
    for p in sensor:
        jitter = rotvec_to_matrix([0, 0, rng.uniform(0, np.radians(az_step_deg))])
        d = dirs @ jitter.T
        t, nrm = _cast(scene, np.tile(p - centre, (len(d), 1)), d)
        ok = t < max_range_m
        r = t[ok] + rng.normal(scale=noise_m, size=int(ok.sum()))
        hit = p + d[ok] * r[:, None]
        floor = (np.abs(nrm[ok, 2]) > 0.9) & (hit[:, 2] < floor_z + 0.15)  # the floor is not in the cloud
        pts.append(hit[~floor])
    return Walk(np.vstack(pts), sensor, floor_z, name, n_clutter)


def random_slam_frame(rng, max_offset_m: float = 20.0, max_tilt_deg: float = 0.3) -> np.ndarray:
    """BIM -> SLAM rigid transform: random heading, horizontal offset up to ``max_offset_m``, up to 1 m
    of height, and a gravity error up to ``max_tilt_deg``."""
    heading = rng.uniform(-np.pi, np.pi)
    r = max_offset_m * np.sqrt(rng.uniform())
    a = rng.uniform(-np.pi, np.pi)
    axis = rng.normal(size=2)
    tilt_rad = np.radians(rng.uniform(0, max_tilt_deg))
    tilt = rotvec_to_matrix(np.append(axis / np.linalg.norm(axis), 0) * tilt_rad)
    return make_pose(tilt @ rotvec_to_matrix([0, 0, heading]), [r * np.cos(a), r * np.sin(a),
                                                                rng.uniform(-1, 1)])


def moved(walk: Walk, T_bim_to_slam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return transform_points(T_bim_to_slam, walk.points), transform_points(T_bim_to_slam, walk.sensor)
