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
