"""The world a walk through a real IFC renders and scans: render kinds per IFC class, as-built switches.

As-built switches change only the rendered/scanned meshes (never the IFC) and each becomes manifest
``deviations`` entries that ``scene.as_built`` re-applies:

- ``moved-wall``: one wall the walk passes (0.6-3 m from the route) moved 0.2 m along its normal, away
  from the route (``kind: moved``);
- ``furniture``: 3-6 boxes (tables, cabinets) against walls, off the route (``kind: clutter``);
- ``people``: 2-3 standing people near the route (``kind: person``);
- ``missing-floor``: 2 cm floor planes over the patches (0.25 m2 or more) of the walkable area that have
  no slab under them (``kind: floor_plane``; skipped, with the reason, when slabs cover it all);
- ``ceiling``: a suspended ceiling 2 cm thick over the storey's footprint box, 0.3 m under the slab
  above, at most 2.6 m above the floor (``kind: suspended_ceiling``).
Doors the route passes through are always rendered open (leaf removed, ``kind: removed``).
All positions BIM frame, metres.
"""

from __future__ import annotations

import numpy as np

from .floorplan import FloorPlan

SWITCHES = ("moved-wall", "furniture", "people", "missing-floor", "ceiling")
WALL_MOVE_M = 0.2
PERSON_HEIGHT_M = 1.76

_KINDS = (
    (("IfcWall", "IfcCurtainWall", "IfcPlate", "IfcBuildingElementProxy"), "wall"),
    (("IfcSlab", "IfcCovering", "IfcRoof", "IfcFooting"), "slab"),
    (("IfcDoor",), "door"),
    (("IfcWindow",), "window"),
    (("IfcColumn", "IfcBeam", "IfcMember"), "column"),
    (("IfcStair", "IfcRailing", "IfcRamp"), "stair"),
    (("IfcFurnishingElement", "IfcFurniture", "IfcFlowTerminal"), "clutter"),
    (("IfcSite",), "floor"),
)


def kind_of(ifc_class: str) -> str:
    """Render kind (a key of scene.MATERIALS) of an IFC class (subclasses by name prefix)."""
    for prefixes, kind in _KINDS:
        if any(ifc_class.startswith(p) for p in prefixes):
            return kind
    return "wall"


def route_samples(poly: np.ndarray, step_m: float = 0.05) -> np.ndarray:
    out = [poly[:1]]
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step_m)))
        out.append(a + np.linspace(0, 1, n + 1)[1:, None] * (b - a))
    return np.vstack(out)


def _dist_to_route(xy: np.ndarray, samples: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(samples).query(np.atleast_2d(xy))[0]


def doors_passed(model, samples: np.ndarray, plan: FloorPlan) -> list[dict]:
    """Doors whose plan box (grown 5 cm) the route crosses: rendered open."""
    out = []
    for m in model.meshes:
        if not m.element.ifc_class.startswith("IfcDoor"):
            continue
        v = m.world_vertices()
        if v[:, 2].max() < plan.floor_z + 0.5 or v[:, 2].min() > plan.floor_z + 1.5:
            continue
        lo, hi = v[:, :2].min(0) - 0.05, v[:, :2].max(0) + 0.05
        inside = np.all((samples >= lo) & (samples <= hi), axis=1)
        if inside.any():
            out.append(
                {
                    "kind": "removed",
                    "guid": m.element.guid,
                    "ifc_class": m.element.ifc_class,
                    "name": m.element.name,
                    "reason": "door open: the walk passes through it",
                }
            )
    return out


def moved_wall(model, samples, plan: FloorPlan, rng) -> dict | None:
    """One wall 0.6-3 m from the route, at least 1.5 m long, moved WALL_MOVE_M away from the route, such
    that the route keeps 0.3 m from it."""
    cands = []
    for m in model.meshes:
        e = m.element
        if not e.ifc_class.startswith("IfcWall") or e.storey != plan.storey:
            continue
        v = m.world_vertices()
        if v[:, 2].min() > plan.floor_z + 1.0 or v[:, 2].max() < plan.floor_z + 1.8:
            continue
        xy = v[:, :2]
        c = xy.mean(0)
        w, U = np.linalg.eigh(np.cov((xy - c).T))
        length = 2 * np.abs((xy - c) @ U[:, 1]).max()
        if length < 1.5:
            continue
        d = _dist_to_route(xy, samples)
        if not (0.6 <= d.min() <= 3.0):
            continue
        normal = U[:, 0]
        near = samples[np.argmin(_dist_to_route(samples, xy))]
        if (near - c) @ normal > 0:
            normal = -normal
        offset = np.array([*(WALL_MOVE_M * normal), 0.0])
        if _dist_to_route(xy + offset[:2], samples).min() < 0.3:
            continue
        cands.append((e, offset, v.mean(0), length))
    if not cands:
        return None
    e, offset, centre, length = cands[int(rng.integers(len(cands)))]
    return {
        "kind": "moved",
        "guid": e.guid,
        "ifc_class": e.ifc_class,
        "name": e.name,
        "offset_m": [round(float(x), 6) for x in offset],
        "distance_m": WALL_MOVE_M,
        "planned_center_m": [float(x) for x in centre],
        "wall_length_m": round(float(length), 3),
        "switch": "moved-wall",
    }


def _spots(plan: FloorPlan, samples, rng, n, clear_range, route_min, route_max, spacing):
    """Up to n free cells with wall clearance in ``clear_range`` and route distance in range, spaced."""
    ok = plan.free & (plan.clearance >= clear_range[0]) & (plan.clearance <= clear_range[1])
    cells = np.argwhere(ok)
    if not len(cells):
        return []
    xy = plan.to_xy(cells[:, 0], cells[:, 1])
    d = _dist_to_route(xy, samples)
    xy = xy[(d >= route_min) & (d <= route_max)]
    out = []
    for k in rng.permutation(len(xy)):
        if all(np.linalg.norm(xy[k] - p) >= spacing for p in out):
            out.append(xy[k])
        if len(out) >= n:
            break
    return out


def furniture(plan: FloorPlan, samples, rng, n: int) -> list[dict]:
    out = []
    for k, (x, y) in enumerate(_spots(plan, samples, rng, n, (0.4, 0.9), 0.9, 3.0, 1.2)):
        sx, sy, sz = rng.uniform(0.5, 1.1), rng.uniform(0.4, 0.8), rng.uniform(0.45, 1.2)
        half = np.array([sx, sy]) / 2
        # keep it out of walls: shrink to the local clearance
        s = min(1.0, (plan.clearance_at([[x, y]])[0] - 0.05) / np.hypot(*half))
        sx, sy = sx * s, sy * s
        out.append(
            {
                "kind": "clutter",
                "not_in_bim": True,
                "switch": "furniture",
                "name": f"Furniture {k}",
                "center_m": [float(x), float(y), plan.floor_z + sz / 2],
                "size_m": [sx, sy, sz],
            }
        )
    return out


def people(plan: FloorPlan, samples, rng, n: int) -> list[dict]:
    return [
        {
            "kind": "person",
            "not_in_bim": True,
            "switch": "people",
            "name": f"Person {k}",
            "position_m": [float(x), float(y), plan.floor_z],
            "height_m": PERSON_HEIGHT_M,
        }
        for k, (x, y) in enumerate(_spots(plan, samples, rng, n, (0.5, 10.0), 1.2, 3.0, 1.0))
    ]


def floor_planes(plan: FloorPlan, min_area_m2: float = 0.25) -> tuple[list[dict], str | None]:
    """Floor planes (2 cm boxes, top 5 mm above the floor level) over each patch of the walkable area
    (grown 0.4 m) that has no slab under it and covers at least ``min_area_m2``."""
    from scipy import ndimage

    walk = ndimage.binary_dilation(plan.free, iterations=int(0.4 / plan.cell_m))
    bare = walk & ~plan.slab
    lab, n = ndimage.label(bare)
    out = []
    for k, sl in enumerate(ndimage.find_objects(lab)):
        area = float((lab[sl] == k + 1).sum()) * plan.cell_m**2
        if area < min_area_m2:
            continue
        lo = plan.to_xy(sl[0].start, sl[1].start)[0] - plan.cell_m / 2
        hi = plan.to_xy(sl[0].stop - 1, sl[1].stop - 1)[0] + plan.cell_m / 2
        centre = [*((lo + hi) / 2).tolist(), plan.floor_z - 0.005]
        out.append({"kind": "floor_plane", "not_in_bim": True, "switch": "missing-floor",
                    "name": f"Floor plane {len(out)}", "center_m": centre,
                    "size_m": [*(hi - lo).tolist(), 0.02], "bare_area_m2": round(area, 3)})  # fmt: skip
    if not out:
        share = 100 * (1 - bare.sum() / max(walk.sum(), 1))
        return [], f"slabs cover {share:.0f}% of the walkable area (no bare patch of {min_area_m2} m2)"
    return out, None


def suspended_ceiling(plan: FloorPlan) -> tuple[dict | None, str | None]:
    top = plan.floor_z + 2.6 if plan.ceiling_z is None else min(plan.ceiling_z - 0.3, plan.floor_z + 2.6)
    if top < plan.floor_z + 2.15:
        return None, f"the slab above is {plan.ceiling_z - plan.floor_z:.2f} m over the floor: no room"
    cells = np.argwhere(plan.footprint)
    lo = plan.to_xy(*cells.min(0)[:, None])[0] - plan.cell_m / 2
    hi = plan.to_xy(*cells.max(0)[:, None])[0] + plan.cell_m / 2
    return {
        "kind": "suspended_ceiling",
        "not_in_bim": True,
        "switch": "ceiling",
        "name": "Suspended ceiling",
        "center_m": [*((lo + hi) / 2).tolist(), top + 0.01],
        "size_m": [*(hi - lo).tolist(), 0.02],
    }, None


def as_built_deviations(model, plan: FloorPlan, poly: np.ndarray, switches, rng) -> tuple[list, dict]:
    """(deviations, skipped {switch: reason}) for the requested switches plus the doors passed."""
    unknown = sorted(set(switches) - set(SWITCHES))
    if unknown:
        from ..errors import InputError

        raise InputError(f"unknown --as-built switch(es) {unknown}; choose from {', '.join(SWITCHES)}")
    samples = route_samples(poly)
    out, skipped = doors_passed(model, samples, plan), {}
    if "moved-wall" in switches:
        d = moved_wall(model, samples, plan, rng)
        if d is None:
            skipped["moved-wall"] = "no wall of 1.5 m or more lies 0.6-3 m from the route"
        else:
            out.append(d)
    if "furniture" in switches:
        f = furniture(plan, samples, rng, int(rng.integers(3, 7)))
        out += f
        if not f:
            skipped["furniture"] = "no free spot near a wall off the route"
    if "people" in switches:
        p = people(plan, samples, rng, int(rng.integers(2, 4)))
        out += p
        if not p:
            skipped["people"] = "no free spot near the route"
    if "missing-floor" in switches:
        planes, why = floor_planes(plan)
        out += planes
        if why:
            skipped["missing-floor"] = why
    if "ceiling" in switches:
        d, why = suspended_ceiling(plan)
        if d is None:
            skipped["ceiling"] = why
        else:
            out.append(d)
    return out, skipped
