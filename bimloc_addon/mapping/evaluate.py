"""Position error tables like the digital-twin paper's Table 2: far / medium / near / total zones, mean and
std of the absolute error along each floor axis (BIM X and Y, metres; the paper's X and Z)."""

from __future__ import annotations

import numpy as np

ZONES = ("far", "medium", "near", "total")


def zone_edges(distance_m) -> tuple[float, float]:
    """Distances (m) that split objects into equal-count near / medium / far thirds."""
    d = np.asarray(distance_m, dtype=np.float64)
    d = d[np.isfinite(d)]
    return float(np.quantile(d, 1 / 3)), float(np.quantile(d, 2 / 3))


def error_table(est_xy, true_xy, distance_m, edges: tuple[float, float] | None = None) -> dict:
    """zone -> {"n", "distance_m" (mean), "mean_x", "std_x", "mean_y", "std_y", "mean_xy"} (metres)."""
    est = np.asarray(est_xy, dtype=np.float64).reshape(-1, 2)
    true = np.asarray(true_xy, dtype=np.float64).reshape(-1, 2)
    d = np.asarray(distance_m, dtype=np.float64)
    good = np.isfinite(est).all(axis=1) & np.isfinite(true).all(axis=1)
    lo, hi = edges or zone_edges(d[good])
    err = np.abs(est - true)
    masks = {"near": d < lo, "medium": (d >= lo) & (d < hi), "far": d >= hi, "total": np.ones(len(d), bool)}
    out = {}
    for zone in ZONES:
        m = masks[zone] & good
        e = err[m]
        out[zone] = {
            "n": int(m.sum()),
            "distance_m": float(d[m].mean()) if m.any() else float("nan"),
            "mean_x": float(e[:, 0].mean() if m.any() else np.nan),
            "std_x": float(e[:, 0].std() if m.any() else np.nan),
            "mean_y": float(e[:, 1].mean() if m.any() else np.nan),
            "std_y": float(e[:, 1].std() if m.any() else np.nan),
            "mean_xy": float(np.linalg.norm(est[m] - true[m], axis=1).mean() if m.any() else np.nan),
        }
    out["edges_m"] = [lo, hi]
    return out


def table_markdown(tables: dict[str, dict]) -> str:
    """Markdown: one row per (method, zone); ``tables`` maps a method label to an error_table."""
    lines = [
        "| method | zone | n | mean distance (m) | mean abs X (m) | std X (m) | mean abs Y (m) | std Y (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, t in tables.items():
        for zone in ZONES:
            r = t[zone]
            lines.append(
                f"| {label} | {zone} | {r['n']} | {r['distance_m']:.2f} | {r['mean_x']:.4f} | "
                f"{r['std_x']:.4f} | {r['mean_y']:.4f} | {r['std_y']:.4f} |"
            )
    return "\n".join(lines)


def read_truth(path) -> dict[int, np.ndarray]:
    """objects_gt.csv -> frame -> (K, 2) true floor positions (columns ``frame``, ``x``, ``y``; others
    ignored)."""
    import csv
    from pathlib import Path

    from ..errors import InputError

    path = Path(path)
    out: dict[int, list] = {}
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        for lineno, r in enumerate(reader, 2):
            try:
                out.setdefault(int(float(r["frame"])), []).append([float(r["x"]), float(r["y"])])
            except (KeyError, TypeError, ValueError):
                raise InputError(f"{path}:{lineno}: expected numbers in columns frame, x, y") from None
    return {k: np.array(v) for k, v in out.items()}


def match_to_truth(est_xy: np.ndarray, true_xy: np.ndarray, gate_m: float = 1.0) -> list[tuple[int, int]]:
    """(estimate, truth) index pairs of one frame with the least total distance, each within ``gate_m``."""
    from .tracking import linear_assignment

    ok = np.flatnonzero(np.isfinite(est_xy).all(axis=1))
    if not len(ok) or not len(true_xy):
        return []
    d = np.linalg.norm(est_xy[ok, None, :2] - true_xy[None, :, :2], axis=2)
    return [(int(ok[i]), j) for i, j in linear_assignment(d) if d[i, j] < gate_m]


def evaluate_scene(folder, T_wc=None) -> dict:
    """Error tables of a CCTV scene folder (camera.json, detections_coco.json, objects_gt.csv,
    floor_points.csv, optional model.ifc): the paper's method (pinhole, box bottom centre, no footprint)
    and ours, each without and with the paper's linear regression (fitted on objects of even frames,
    scored on odd frames), and ours with the correction chosen on the surveyed floor points. ``T_wc``:
    map with this camera pose instead of the file's (a mis-calibrated camera)."""
    from pathlib import Path

    from ..formats.camera_file import read_camera_file
    from ..formats.detections import read_detections
    from .calibration import read_points
    from .correction import fit_correction, select_correction
    from .floor import PlaneFloor, load_floor
    from .place import ObjectMapper

    folder = Path(folder)
    cam = read_camera_file(folder / "camera.json")
    intr = cam.intrinsics
    T = cam.T_wc if T_wc is None else np.asarray(T_wc, dtype=np.float64)  # the pose the mapping believes
    dets = read_detections(folder / "detections_coco.json", intr.width, intr.height)
    truth = read_truth(folder / "objects_gt.csv")
    model = folder / "model.ifc"
    floor = load_floor(model, T[:3, 3]) if model.is_file() else PlaneFloor(0.0)
    ours = ObjectMapper(intr, T, floor)
    paper = ObjectMapper(intr.pinhole(), T, floor, refine=False)  # its .front: the box bottom on the floor
    rows: dict[str, list] = {"paper": [], "ours": []}
    for f in dets.frames:
        g = truth.get(f.frame)
        if g is None:
            continue
        for label, pos in (
            ("ours", ours.place(f.boxes, f.classes).positions),
            ("paper", paper.place(f.boxes, f.classes).front),
        ):
            for i, j in match_to_truth(pos, g):
                rows[label].append((f.frame, *pos[i, :2], *g[j], np.hypot(*(g[j] - T[:2, 3]))))
    arr = {k: np.array(v).reshape(-1, 6) for k, v in rows.items()}
    if not len(arr["ours"]):
        from ..errors import InputError

        raise InputError(f"{folder}: no detection matched a true object position")
    edges = zone_edges(arr["ours"][:, 5])
    tables, fits = {}, {}
    for label in ("paper", "ours"):
        a = arr[label]
        tables[f"{label}, no correction"] = error_table(a[:, 1:3], a[:, 3:5], a[:, 5], edges)
        train, test = a[a[:, 0] % 2 == 0], a[a[:, 0] % 2 == 1]
        lin = fit_correction("linear", train[:, 1:3], train[:, 3:5])
        fits[label] = lin.params
        tables[f"{label} + linear regression"] = error_table(
            lin.apply(test[:, 1:3]), test[:, 3:5], test[:, 5], edges
        )
    chosen = None
    if (folder / "floor_points.csv").is_file():
        pts = read_points(folder / "floor_points.csv")
        est = ours.floor_points(pts.pixels)[:, :2]
        good = np.isfinite(est).all(axis=1)
        chosen = select_correction(est[good], pts.world[good, :2])
        a = arr["ours"]
        tables[f"ours + surveyed-point correction ({chosen.model})"] = error_table(
            chosen.apply(a[:, 1:3]), a[:, 3:5], a[:, 5], edges
        )
    return {
        "tables": tables,
        "linear_fits": fits,
        "chosen": chosen.to_dict() if chosen else None,
        "edges_m": edges,
        "floor": floor.description,
        "intrinsics": intr,
        "T_wc": T,
        "mapper": ours,
        "detections": dets,
    }
