"""The corridor building: two storeys, a corridor along +X with rooms on both sides, a stair hall.

Plan (metres, BIM frame): the building spans x in [0, L], y in [0, 10] with L = 4 * rooms + 4. The
corridor runs along X at y in [4, 6]; rooms 4 m wide lie south (y < 4) and north (y > 6); the last 4 m
(x > L - 4) are the stair hall with a straight stair along +Y. Storeys are 3.2 m apart, slabs 0.2 m
thick, so the clear height is 3.0 m. Every room has a door on the corridor and a window outside;
columns (0.3 m square) stand at the corridor walls where the partitions meet them.
"""

from __future__ import annotations

from .world import World

STOREY_HEIGHT = 3.2
SLAB = 0.2
CLEAR = STOREY_HEIGHT - SLAB
WIDTH_Y = 10.0
CORRIDOR = (4.0, 6.0)
EXT_T, INT_T, PART_T = 0.3, 0.2, 0.15
DOOR_W, DOOR_H, DOOR_T = 0.9, 2.1, 0.05
WIN_W, WIN_H, WIN_SILL, WIN_T = 1.2, 1.2, 0.9, 0.08
STAIR_RISERS, STAIR_TREAD = 16, 0.26


def length(rooms: int) -> float:
    return 4.0 * rooms + 4.0


def door_x(i: int) -> tuple[float, float]:
    """Door opening along X for room i (both sides)."""
    return 4.0 * i + 1.05, 4.0 * i + 1.05 + DOOR_W


def stair_box(L: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Plan extent ((x0, x1), (y0, y1)) of the stair in the hall."""
    return (L - 1.4, L - 0.2), (5.6, 5.6 + STAIR_RISERS * STAIR_TREAD)


def corridor_building(rooms: int, open_door: int | None = None) -> World:
    """The World for ``rooms`` rooms per side; ``open_door`` is the south room whose door stands open."""
    L = length(rooms)
    w = World("BIMLoc corridor", [("Ground floor", 0.0), ("First floor", STOREY_HEIGHT)])
    stair = stair_box(L)
    for s, (sname, z) in enumerate(w.storeys):
        _add_floor_slab(w, s, sname, z, L, stair)
        _add_exterior_walls(w, rooms, s, z, L)
        for cy, side, sign in ((CORRIDOR[0], "south", -1), (CORRIDOR[1], "north", 1)):
            _add_corridor_side(w, rooms, s, z, L, cy, side, sign, open_door)
    _add_roof_and_stair(w, L, stair)
    return w


def _add_floor_slab(w: World, s: int, sname: str, z: float, L: float, stair) -> None:
    """Floor slab of storey ``s`` (top at ``z`` m); the first floor's slab has the stair opening."""
    hx, hy = EXT_T / 2, EXT_T / 2
    (sx0, sx1), (sy0, sy1) = stair
    slab_open = [((sx0 - 0.1, sy0 - 0.1, z - SLAB - 0.01), (sx1 + 0.1, sy1 + 0.1, z + 0.01))] if s > 0 else []
    w.add(
        "IfcSlab",
        f"Slab {sname}",
        s,
        "slab",
        [((-hx, -hy, z - SLAB), (L + hx, WIDTH_Y + hy, z))],
        slab_open,
        predefined_type="FLOOR",
    )


def _add_exterior_walls(w: World, rooms: int, s: int, z: float, L: float) -> None:
    """South and north exterior walls with one window per room (and their windows), then west and east."""
    hx, hy = EXT_T / 2, EXT_T / 2
    top = z + CLEAR
    win_south, win_north = [], []
    for i in range(rooms + 1):
        x0 = 4.0 * i + 1.4
        win_south.append((x0, WIN_SILL + z, 0.0))
        win_north.append((x0, WIN_SILL + z, WIDTH_Y))
    for wy, wins, side in ((0.0, win_south, "south"), (WIDTH_Y, win_north, "north")):
        openings = [
            ((x0, wy - hy - 0.01, zz), (x0 + WIN_W, wy + hy + 0.01, zz + WIN_H)) for x0, zz, _ in wins
        ]
        w.add(
            "IfcWall",
            f"Exterior wall {side} {s}",
            s,
            "wall",
            [((-hx, wy - hy, z), (L + hx, wy + hy, top))],
            openings,
        )
        for k, (x0, zz, _) in enumerate(wins):
            w.add(
                "IfcWindow",
                f"Window {side} {k} {s}",
                s,
                "window",
                [((x0, wy - WIN_T / 2, zz), (x0 + WIN_W, wy + WIN_T / 2, zz + WIN_H))],
                predefined_type="WINDOW",
            )
    for wx, side in ((0.0, "west"), (L, "east")):
        w.add(
            "IfcWall",
            f"Exterior wall {side} {s}",
            s,
            "wall",
            [((wx - hx, hy, z), (wx + hx, WIDTH_Y - hy, top))],
        )


def _add_corridor_side(w: World, rooms, s, z, L, cy, side, sign, open_door) -> None:
    """One corridor wall (at y = ``cy`` m) with its door openings, its doors, and the partitions and
    columns of the rooms on that side (``sign`` -1: south, below ``cy``; +1: north)."""
    hx, hy = EXT_T / 2, EXT_T / 2
    top = z + CLEAR
    openings = [
        ((a, cy - INT_T / 2 - 0.01, z), (b, cy + INT_T / 2 + 0.01, z + DOOR_H))
        for a, b in (door_x(i) for i in range(rooms))
    ]
    w.add(
        "IfcWall",
        f"Corridor wall {side} {s}",
        s,
        "wall",
        [((hx, cy - INT_T / 2, z), (L - 4.0, cy + INT_T / 2, top))],
        openings,
    )
    for i in range(rooms):
        a, b = door_x(i)
        if s == 0 and side == "south" and i == open_door:  # leaf swung into the room
            leaf = (
                (a, cy - INT_T / 2 - DOOR_W + 0.02, z),
                (a + DOOR_T, cy - INT_T / 2, z + DOOR_H - 0.01),
            )
        else:
            leaf = ((a + 0.01, cy - DOOR_T / 2, z), (b - 0.01, cy + DOOR_T / 2, z + DOOR_H - 0.01))
        w.add("IfcDoor", f"Door {side} {i} {s}", s, "door", [leaf], predefined_type="DOOR")
    for i in range(1, rooms + 1):
        x = 4.0 * i
        y_lo, y_hi = (hy, cy - INT_T / 2) if sign < 0 else (cy + INT_T / 2, WIDTH_Y - hy)
        w.add(
            "IfcWall",
            f"Partition {side} {i} {s}",
            s,
            "wall",
            [((x - PART_T / 2, y_lo, z), (x + PART_T / 2, y_hi, top))],
        )
    for i in range(1, rooms + 1):
        x = 4.0 * i
        c_lo, c_hi = (cy - 0.05, cy + 0.25) if sign < 0 else (cy - 0.25, cy + 0.05)
        w.add(
            "IfcColumn",
            f"Column {side} {i} {s}",
            s,
            "column",
            [((x - 0.15, c_lo, z), (x + 0.15, c_hi, top))],
            predefined_type="COLUMN",
        )


def _add_roof_and_stair(w: World, L: float, stair) -> None:
    """The roof slab over the first floor and the straight stair from the ground floor to the first."""
    hx, hy = EXT_T / 2, EXT_T / 2
    (sx0, sx1), (sy0, _) = stair
    zr = STOREY_HEIGHT + CLEAR
    w.add(
        "IfcSlab",
        "Roof slab",
        1,
        "slab",
        [((-hx, -hy, zr), (L + hx, WIDTH_Y + hy, zr + SLAB))],
        predefined_type="ROOF",
    )
    steps = [
        (
            (sx0, sy0 + k * STAIR_TREAD, 0.0),
            (sx1, sy0 + (k + 1) * STAIR_TREAD, (k + 1) * STOREY_HEIGHT / STAIR_RISERS),
        )
        for k in range(STAIR_RISERS)
    ]
    w.add("IfcStair", "Stair ground to first floor", 0, "stair", steps, predefined_type="STRAIGHT_RUN_STAIR")


def moved_column_name() -> str:
    """The as-built deviation: this column stands 0.7 m further along +X than planned."""
    return "Column south 1 0"
