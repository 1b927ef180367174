"""A simulated office storey for LiDAR tests and benchmarks: the planned BIM and the as-built world.

One storey (elevation 0 m, clear height 3 m, BIM frame, metres, Z up): a corridor along x (y in [0, 2])
with 16 rooms on each side for x < 48 m (3 m x 6 m, a door of 0.9 m each, desks, chairs with round legs,
a cabinet, a round column, two lamps, a window sill) and then 24 m of corridor between plain walls (a
featureless stretch). About 520 elements and 55 k triangles: a storey of an office model.

As-built switches (``switches``, a set of names): ``moved-wall`` (the partition at x = 6 m is 0.5 m
further east), ``furniture`` (crates and a shelf the BIM lacks), ``people`` (three people walking in the
corridor, moving from scan to scan), ``missing-floor`` (the BIM has no floor slab; the world does) and
``missing-ceiling`` (the same for the ceiling slab). Faces the BIM lacks have element -1 in the world.
"""

from __future__ import annotations

import numpy as np

from ..meshes import box_mesh
from ..transforms import make_pose, rotvec_to_matrix

ROOM_W, ROOM_D, N_ROOMS = 3.0, 6.0, 16  # per side
ROOMS_END_X, LENGTH_X = 48.0, 72.0
HEIGHT, ELEVATION = 3.0, 0.0
MOVED_WALL = "Partition S2"  # the partition at x = 6 m between south rooms 1 and 2
MOVED_WALL_OFFSET = np.array([0.5, 0.0, 0.0])
SWITCHES = ("moved-wall", "furniture", "people", "missing-floor", "missing-ceiling")


def cylinder_mesh(cx: float, cy: float, r: float, z0: float, z1: float, segments: int):
    """A closed vertical cylinder (outward triangles): ``4 * segments`` triangles."""
    a = 2 * np.pi * np.arange(segments) / segments
    ring = np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])
    v = np.vstack(
        [
            np.column_stack([ring, np.full(segments, z0)]),
            np.column_stack([ring, np.full(segments, z1)]),
            [[cx, cy, z0], [cx, cy, z1]],
        ]
    )
    i = np.arange(segments)
    j = (i + 1) % segments
    b, t = 2 * segments, 2 * segments + 1
    f = np.vstack(
        [
            np.column_stack([i, j, j + segments]),
            np.column_stack([i, j + segments, i + segments]),
            np.column_stack([np.full(segments, b), j, i]),
            np.column_stack([np.full(segments, t), i + segments, j + segments]),
        ]
    )
    return v, f.astype(np.int32)


def _chair(x, y):
    parts = [
        box_mesh((x - 0.22, y - 0.22, 0.42), (x + 0.22, y + 0.22, 0.47)),
        box_mesh((x - 0.22, y + 0.18, 0.47), (x + 0.22, y + 0.22, 0.9)),
    ]
    parts += [
        cylinder_mesh(x + dx, y + dy, 0.015, 0.0, 0.42, 16) for dx in (-0.19, 0.19) for dy in (-0.19, 0.19)
    ]
    return _merge(parts)


def _desk(x0, y0, x1, y1):
    parts = [box_mesh((x0, y0, 0.72), (x1, y1, 0.75))]
    parts += [
        box_mesh((x - 0.025, y - 0.025, 0.0), (x + 0.025, y + 0.025, 0.72))
        for x in (x0 + 0.05, x1 - 0.05)
        for y in (y0 + 0.05, y1 - 0.05)
    ]
    return _merge(parts)


def _merge(parts):
    vs, fs, n = [], [], 0
    for v, f in parts:
        vs.append(v)
        fs.append(f + n)
        n += len(v)
    return np.vstack(vs), np.vstack(fs)


def _parts(switches: frozenset[str], as_built: bool):
    """(name, ifc class, (v, f), in the BIM, in the world) for every part of the storey, where it stands
    as built (``as_built``) or as planned."""
    out = _shell_parts(switches)
    for side, wall_y, room_y, sgn in (
        ("S", (-0.2, 0.0), (-6.2, -0.2), -1),
        ("N", (2.0, 2.2), (2.2, 8.4), 1),
    ):
        for k in range(N_ROOMS):
            out += _room_parts(side, k, wall_y, room_y, sgn, switches, as_built)
    if "furniture" in switches:
        out += [
            _part("crate corridor", None, box_mesh((14.0, 0.25, 0.0), (14.8, 0.85, 1.0)), bim=False),
            _part("crate corridor 2", None, box_mesh((30.0, 1.3, 0.0), (30.6, 1.9, 0.8)), bim=False),
            _part("shelf room S1", None, box_mesh((3.1, -5.0, 0.0), (3.5, -3.2, 1.6)), bim=False),
            _part("crate featureless", None, box_mesh((58.0, 0.2, 0.0), (58.9, 0.9, 1.1)), bim=False),
        ]
    return out


def _part(name, cls, mesh, bim=True, world=True):
    """One row of ``_parts``: in the BIM (``bim``) and in the scanned world (``world``)."""
    return (name, cls, mesh, bim, world)


def _shell_parts(switches: frozenset[str]) -> list:
    """Floor and ceiling slabs (left out of the BIM by missing-floor / missing-ceiling), the outer walls
    and the corridor walls past the rooms."""
    return [
        _part(
            "Floor slab",
            "IfcSlab",
            box_mesh((-0.2, -6.4, -0.3), (LENGTH_X + 0.2, 8.6, 0.0)),
            bim="missing-floor" not in switches,
        ),
        _part(
            "Ceiling slab",
            "IfcSlab",
            box_mesh((-0.2, -6.4, HEIGHT), (LENGTH_X + 0.2, 8.6, HEIGHT + 0.3)),
            bim="missing-ceiling" not in switches,
        ),
        _part("Wall west", "IfcWall", box_mesh((-0.2, -6.4, 0), (0.0, 8.6, HEIGHT))),
        _part("Wall east", "IfcWall", box_mesh((LENGTH_X, -6.4, 0), (LENGTH_X + 0.2, 8.6, HEIGHT))),
        _part("Facade south", "IfcWall", box_mesh((0.0, -6.4, 0), (ROOMS_END_X, -6.2, HEIGHT))),
        _part("Facade north", "IfcWall", box_mesh((0.0, 8.4, 0), (ROOMS_END_X, 8.6, HEIGHT))),
        _part(
            "Corridor wall south east", "IfcWall", box_mesh((ROOMS_END_X, -0.2, 0), (LENGTH_X, 0.0, HEIGHT))
        ),
        _part(
            "Corridor wall north east", "IfcWall", box_mesh((ROOMS_END_X, 2.0, 0), (LENGTH_X, 2.2, HEIGHT))
        ),
        _part(
            "Room block end south",
            "IfcWall",
            box_mesh((ROOMS_END_X - 0.06, -6.2, 0), (ROOMS_END_X, -0.2, HEIGHT)),
        ),
        _part(
            "Room block end north",
            "IfcWall",
            box_mesh((ROOMS_END_X - 0.06, 2.2, 0), (ROOMS_END_X, 8.4, HEIGHT)),
        ),
    ]


def _room_parts(
    side: str, k: int, wall_y, room_y, sgn: int, switches: frozenset[str], as_built: bool
) -> list:
    """Room ``k`` on ``side`` ("S": ``sgn`` -1, "N": +1): its corridor wall (y span ``wall_y``, m) with
    the door, the partition to room k-1 (moved by moved-wall as built), furniture, column, lamps, window;
    the room spans ``room_y``."""
    (wy0, wy1), (ry0, ry1) = wall_y, room_y
    x0 = k * ROOM_W
    d0, d1 = x0 + 1.0, x0 + 1.9  # the door
    # the door leaf stands open against the room side of the corridor wall, hinged at d0
    leaf_y = (wy0 - 0.9, wy0) if sgn < 0 else (wy1, wy1 + 0.9)
    out = [
        _part(f"Corridor wall {side}{k} a", "IfcWall", box_mesh((x0, wy0, 0), (d0, wy1, HEIGHT))),
        _part(f"Corridor wall {side}{k} b", "IfcWall", box_mesh((d1, wy0, 0), (x0 + ROOM_W, wy1, HEIGHT))),
        _part(f"Lintel {side}{k}", "IfcWall", box_mesh((d0, wy0, 2.1), (d1, wy1, HEIGHT))),
        _part(f"Door {side}{k}", "IfcDoor", box_mesh((d0 - 0.05, leaf_y[0], 0.0), (d0, leaf_y[1], 2.1))),
    ]
    if k > 0:
        moved = f"Partition {side}{k}" == MOVED_WALL and "moved-wall" in switches and as_built
        dx = MOVED_WALL_OFFSET if moved else np.zeros(3)
        out.append(
            _part(
                f"Partition {side}{k}",
                "IfcWall",
                box_mesh(np.array((x0 - 0.06, ry0, 0)) + dx, np.array((x0 + 0.06, ry1, HEIGHT)) + dx),
            )
        )
    far = ry0 if sgn < 0 else ry1  # the facade side of the room
    yd = far - sgn * 0.8  # desks along the facade
    ylo, yhi = sorted((far, yd))
    out.append(_part(f"Desk {side}{k} a", "IfcFurniture", _desk(x0 + 0.2, ylo + 0.05, x0 + 1.4, yhi)))
    out.append(_part(f"Desk {side}{k} b", "IfcFurniture", _desk(x0 + 1.6, ylo + 0.05, x0 + 2.8, yhi)))
    for j, cx in enumerate((x0 + 0.6, x0 + 1.1, x0 + 2.0, x0 + 2.5)):
        out.append(_part(f"Chair {side}{k} {j}", "IfcFurniture", _chair(cx, yd - sgn * 0.5)))
    cy = 0.5 * (ry0 + ry1)
    out.append(_part(f"Column {side}{k}", "IfcColumn", cylinder_mesh(x0 + 2.4, cy, 0.2, 0.0, HEIGHT, 96)))
    cab_y = (wy0 - 0.5, wy0) if sgn < 0 else (wy1, wy1 + 0.5)
    out.append(
        _part(
            f"Cabinet {side}{k}",
            "IfcFurniture",
            box_mesh((x0 + 2.1, cab_y[0], 0.0), (x0 + 2.9, cab_y[1], 1.9)),
        )
    )
    for j, lx in enumerate((x0 + 0.9, x0 + 2.1)):
        out.append(
            _part(
                f"Lamp {side}{k} {j}",
                "IfcLightFixture",
                box_mesh((lx - 0.6, cy - 0.15, HEIGHT - 0.06), (lx + 0.6, cy + 0.15, HEIGHT)),
            )
        )
    sill = (far, far + 0.15) if sgn < 0 else (far - 0.15, far)
    out.append(
        _part(f"Window {side}{k}", "IfcWindow", box_mesh((x0 + 0.5, sill[0], 0.85), (x0 + 2.5, sill[1], 0.9)))
    )
    return out


def office_storey(switches=(), bim: bool = True):
    """The planned storey (``bim``) or the as-built world with ``switches``. Returns (vertices, faces,
    face_element, elements) with ``elements`` {index: (name, ifc_class, guid)}; parts outside the BIM have
    element -1. Element indices are the same in both (a part missing from one is skipped, not renumbered)."""
    sw = frozenset(switches)
    unknown = sw - set(SWITCHES)
    if unknown:
        raise ValueError(f"unknown as-built switches {sorted(unknown)} (known: {list(SWITCHES)})")
    verts, faces, owner, elements, n = [], [], [], {}, 0
    for i, (name, cls, (v, f), in_bim, in_world) in enumerate(_parts(sw, as_built=not bim)):
        if (bim and not in_bim) or (not bim and not in_world):
            continue
        e = i if in_bim else -1
        if in_bim:
            elements[i] = (name, cls, f"OFFICE{i:016d}")
        verts.append(v)
        faces.append(f + n)
        owner.append(np.full(len(f), e, dtype=np.int32))
        n += len(v)
    return np.vstack(verts), np.vstack(faces).astype(np.int32), np.concatenate(owner), elements


def office_walk(rate_hz: float = 10.0, speed_m_s: float = 1.2, height_m: float = 1.35, seed: int = 0):
    """(timestamps, sensor-to-world poses) of a hand-held walk: out of south room 1 through its door,
    east along the corridor past the rooms and through the featureless stretch to x = 66 m. Sensor frame
    x forward, y left, z up; sway, gait bob and small tilts."""
    way = np.array([(4.45, -3.2), (4.45, 0.6), (5.6, 1.0), (66.0, 1.0)])
    seg = np.linalg.norm(np.diff(way, axis=0), axis=1)
    total = float(seg.sum())
    s = np.arange(0.0, total, speed_m_s / rate_hz)
    ts = np.arange(len(s)) / rate_hz
    cum = np.r_[0.0, np.cumsum(seg)]
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    a = (s - cum[k]) / seg[k]
    xy = way[k] + a[:, None] * (way[k + 1] - way[k])
    # heading: along the path, smoothed over ~0.8 m so corners turn gradually
    ahead = np.interp(np.minimum(s + 0.8, total), cum, np.arange(len(cum)))
    kk = np.clip(ahead.astype(int), 0, len(seg) - 1)
    aa = ahead - kk
    target = way[kk] + aa[:, None] * (way[kk + 1] - way[kk])
    d = target - xy
    d[np.linalg.norm(d, axis=1) < 1e-6] = (1.0, 0.0)
    yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    yaw = np.convolve(np.pad(yaw, 4, mode="edge"), np.ones(9) / 9, mode="valid")
    ph = np.random.default_rng(seed).uniform(0, 2 * np.pi, 4)
    poses = []
    for t, (x, y), h in zip(ts, xy, yaw, strict=True):
        sway = 0.05 * np.sin(1.1 * t + ph[0])
        R = rotvec_to_matrix([0, 0, h + 0.05 * np.sin(0.7 * t + ph[1])]) @ rotvec_to_matrix(
            [0.02 * np.sin(1.9 * t + ph[2]), 0.015 * np.sin(1.3 * t + ph[3]), 0.0]
        )
        poses.append(
            make_pose(
                R,
                [
                    x - sway * np.sin(h),
                    y + sway * np.cos(h),
                    ELEVATION + height_m + 0.02 * np.sin(2 * np.pi * 1.8 * t),
                ],
            )
        )
    return ts, np.array(poses)


def people_mesh(t: float):
    """Three people (0.45 x 0.3 x 1.75 m boxes) walking along the corridor at time ``t`` (s)."""
    walkers = [(40.0, 0.5, -1.0), (20.0, 1.6, -0.9), (62.0, 1.5, -0.7)]  # x at t = 0, y, velocity
    parts = []
    for x0, y, v in walkers:
        x = x0 + v * t
        parts.append(box_mesh((x - 0.15, y - 0.22, 0.0), (x + 0.15, y + 0.23, 1.75)))
    return _merge(parts)


class _WorldWithPeople:
    """Raycasts the static world and the people of one instant; the nearer hit wins."""

    def __init__(self, static, people):
        self.static, self.people = static, people

    def cast(self, origins, dirs):
        t, face = self.static.cast(origins, dirs)
        tp, fp = self.people.cast(origins, dirs)
        nearer = tp < t
        return np.where(nearer, tp, t), np.where(nearer, -2, face)


def simulate_office(
    switches=("moved-wall", "furniture", "people", "missing-floor"),
    gap=None,
    n_scans: int | None = None,
    seed: int = 0,
    beams: str = "vlp16",
    every: int = 1,
):
    """(timestamps, true poses, scans) of ``office_walk`` in the as-built world. ``gap`` (t0, t1) s drops
    the scans in that window; ``n_scans`` keeps the first ones; ``every`` keeps every n-th pose;
    ``beams`` 'vlp16' (28.8 k rays) or 'os64' (an Ouster-style 64-beam pattern, 131 k rays)."""
    from ..render.raycast import MeshScene
    from .scans import Scan
    from .simulate import OS64_ELEVATIONS_DEG, VLP16_ELEVATIONS_DEG, simulate_scan

    ts, gt = office_walk()
    ts, gt = ts[::every], gt[::every]
    if n_scans is not None:
        ts, gt = ts[:n_scans], gt[:n_scans]
    if gap is not None:
        keep = (ts < gap[0]) | (ts >= gap[1])
        ts, gt = ts[keep], gt[keep]
    v, f, fe, _ = office_storey(switches, bim=False)
    static = MeshScene(v, f, fe)
    rng = np.random.default_rng(seed)
    el, step = (VLP16_ELEVATIONS_DEG, 0.2) if beams == "vlp16" else (OS64_ELEVATIONS_DEG, 360.0 / 2048)
    scans = []
    for k, (t, T) in enumerate(zip(ts, gt, strict=True)):
        scene = _WorldWithPeople(static, MeshScene(*people_mesh(t))) if "people" in switches else static
        pts, _, _ = simulate_scan(scene, T, rng, azimuth_step_deg=step, elevations_deg=el)
        scans.append(Scan(float(t), pts, f"office#{k}", None))
    return ts, gt, scans
