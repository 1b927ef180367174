"""Global alignment without picks (align_global) on walks through the dev IFC models and the corridor.

Per model, ``TRIALS`` walks (bench/align_world.py: raycast scans along a random path on a random walkable
storey, furniture boxes the BIM does not have, floor missing) are moved to a random SLAM frame (heading
uniform, horizontal offset up to 20 m, up to 1 m of height, up to 0.3° of gravity error) and aligned with
the trajectory's positions. Success: < 5 cm (at the walk's centroid) and < 1°. A wrong result reported as
unambiguous is the failure that matters. Also: one 1 M-point cloud, wall and CPU time.
"""

from __future__ import annotations

import json
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.align_world import building_from_model, random_slam_frame, scan_walk
from bench.common import write_section
from bimloc_addon import align, align_global
from bimloc_addon.bim.model import load_model
from bimloc_addon.transforms import rotation_angle

IFC_DIR = Path(__file__).resolve().parents[2] / "shared" / "data" / "ifc"
MODELS = ("AC20-FZK-Haus", "House", "IfcOpenHouse_IFC4", "SmallModelIfc2x3", "duplex")
TRIALS = int(os.environ.get("BIMLOC_BENCH_TRIALS", "20"))


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def errors(E: np.ndarray, at: np.ndarray) -> tuple[float, float]:
    """E = estimate @ truth^-1 (identity when exact): displacement of ``at`` (m) and rotation (deg)."""
    return (float(np.linalg.norm(align.transform_points(E, at[None])[0] - at)),
            float(np.degrees(rotation_angle(E[:3, :3]))))


def corridor_model(tmp: Path):
    from bimloc_addon.synth.building import corridor_building
    from bimloc_addon.synth.ifc_write import write_ifc

    write_ifc(corridor_building(6, open_door=2), tmp / "corridor.ifc", seed_name="bench-align-global")
    return load_model(tmp / "corridor.ifc")


def trial(gm, points, sensor, T) -> dict:
    """One alignment of ``points``/``sensor`` (BIM frame) moved by ``T`` (BIM -> SLAM): its row."""
    src, sen = align.transform_points(T, points), align.transform_points(T, sensor)
    at = points.mean(axis=0)
    w0, c0, load = time.perf_counter(), cpu_s(), os.getloadavg()[0]
    try:
        res = align_global.global_align(src, gm, sensor=sen).result
        e = errors(res.matrix @ T, at)
        in_top = [errors(np.array(h["matrix"]) @ T, at) for h in res.hypotheses]
        right = [k for k, (a, b_) in enumerate(in_top) if a < 0.05 and b_ < 1.0]
        row = {"err_m": e[0], "err_deg": e[1], "ambiguous": res.ambiguous, "confidence": res.confidence,
               "fitness": res.fitness, "why": res.ambiguity, "rank_of_correct": right[0] if right else -1}
    except Exception as exc:  # noqa: BLE001 - a refusal is a result too (counted as flagged)
        row = {"err_m": float("inf"), "err_deg": float("inf"), "ambiguous": True, "confidence": None,
               "fitness": None, "why": f"error: {exc}", "rank_of_correct": -1}
    row.update(wall_s=time.perf_counter() - w0, cpu_s=cpu_s() - c0, load=load, points=len(src))
    row["success"] = bool(row["err_m"] < 0.05 and row["err_deg"] < 1.0)
    return row


def summary(name: str, gm, rows: list, t_map: float) -> dict:
    succ = [r["success"] for r in rows]
    wrong_sure = [not r["success"] and not r["ambiguous"] for r in rows]
    return {"model": name, "map_points": len(gm.points), "map_s": t_map, "trials": rows,
            "success": int(sum(succ)), "n": len(rows), "wrong_unambiguous": int(sum(wrong_sure)),
            "ambiguous": int(sum(r["ambiguous"] for r in rows)),
            "ambiguous_correct_in_top": int(sum(r["ambiguous"] and r["rank_of_correct"] >= 0 for r in rows)),
            # the outcomes that matter besides success: wrong first but flagged, with and without the
            # right alignment among the reported hypotheses
            "wrong_flagged_correct_in_top": int(sum(not r["success"] and r["ambiguous"] and
                                                    r["rank_of_correct"] >= 0 for r in rows)),
            "wrong_flagged_missed": int(sum(not r["success"] and r["ambiguous"] and r["rank_of_correct"] < 0
                                            for r in rows)),
            "success_unflagged": int(sum(r["success"] and not r["ambiguous"] for r in rows)),
            "median_points": float(np.median([r["points"] for r in rows])),
            "median_wall_s": float(np.median([r["wall_s"] for r in rows])),
            "median_cpu_s": float(np.median([r["cpu_s"] for r in rows])),
            "max_cpu_s": float(np.max([r["cpu_s"] for r in rows])),
            "median_load": float(np.median([r["load"] for r in rows])),
            "median_err_cm": float(np.median([r["err_m"] for r in rows if r["success"]] or [np.nan]) * 100)}


def print_row(name, k, row):
    print(name, k, {x: (round(v, 3) if isinstance(v, float) else v) for x, v in row.items()}, flush=True)


def run_model(name, model, rng) -> dict:
    b = building_from_model(model, name)
    t0 = time.perf_counter()
    gm = align_global.GlobalMap.from_model(model)
    t_map = time.perf_counter() - t0
    rows = []
    for k in range(TRIALS):
        walk = scan_walk(b, rng, az_step_deg=3.0, el_step_deg=4.0, max_len_m=40.0)
        row = trial(gm, walk.points, walk.sensor, random_slam_frame(rng))
        row.update(storey=walk.storey, stops=len(walk.sensor))
        rows.append(row)
        print_row(name, k, row)
    return summary(name, gm, rows, t_map)


def table_rows(results) -> list[str]:
    """The table's rows (header: TABLE_HEAD)."""
    return [f"| {r['model']} | {r['n']} | {r['success']} ({r['success'] / r['n'] * 100:.0f}%) | "
            f"{r['success_unflagged']} | {r['ambiguous']} | {r['wrong_flagged_correct_in_top']} | "
            f"{r['wrong_flagged_missed']} | "
            f"**{r['wrong_unambiguous']}** | {r['median_err_cm']:.1f} | {r['median_points']:,.0f} | "
            f"{r['median_cpu_s']:.1f} / {r['max_cpu_s']:.1f} | {r['median_wall_s']:.1f} | "
            f"{r['median_load']:.1f} |"
            for r in results]


DESCRIPTION = (
    "`align_global.global_align` (`align --global`): gravity-aware 4-DOF search (storey height, wall "
    "directions, plan-view wall correlation), ICP of up to 8 hypotheses, scored by fitness and the "
    "free-space test (a point is inside a solid where the nearest face's normal and ray parity agree); the "
    "rivals within 0.1 of the best are refined alike and their height searched by the score (where ICP "
    "leaves the height free, to 0.5 cm by the exact distance to the solids).")
SUCCESS = (
    "Success: < 5 cm at the walk's centroid and < 1°. Times per alignment (map prepared once per model, not "
    "included); the machine was shared (load column: 1-min load average on 2 cores), so judge by CPU time.")
TABLE_HEAD = [
    "| model | trials | success (best right) | success, unflagged | flagged ambiguous | wrong best, flagged, "
    "right one among its hypotheses | wrong best, flagged, right one missing | wrong, reported "
    "unambiguous | median error cm | median points | CPU s median / max | wall s | load |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]


def one_million(model, rng) -> dict:
    b = building_from_model(model, "corridor")
    gm = align_global.GlobalMap.from_model(model)
    walk = scan_walk(b, rng, az_step_deg=1.5, el_step_deg=2.0, max_len_m=50.0)
    pts = walk.points[rng.choice(len(walk.points), 1_000_000, replace=len(walk.points) < 1_000_000)]
    pts = pts + rng.normal(scale=0.003, size=pts.shape)
    T = random_slam_frame(rng)
    src, sensor = align.transform_points(T, pts), align.transform_points(T, walk.sensor)
    w0, c0, load = time.perf_counter(), cpu_s(), os.getloadavg()
    g = align_global.global_align(src, gm, sensor=sensor)
    out = {"points": len(src), "scan_points_unique": len(walk.points), "wall_s": time.perf_counter() - w0,
           "cpu_s": cpu_s() - c0, "load": list(load), "timings_s": g.timings_s}
    e = errors(g.result.matrix @ T, walk.points.mean(axis=0))
    out.update(err_m=e[0], err_deg=e[1], ambiguous=g.result.ambiguous)
    return out


LABELS = ("corridor building (synth, 6 rooms per side)", *MODELS)
PARTS = Path(__file__).resolve().parent / "results" / "align_global_parts"


def main():
    """All models, or (BIMLOC_BENCH_MODELS=a,b, with "1M" for the 1 M-point case) a share of them; with
    BIMLOC_BENCH_PART=NAME the share's figures go to results/align_global_parts/NAME.json, and
    BIMLOC_BENCH_MERGE=1 writes the section from the parts (one run split over processes). Every model has
    its own random stream, so a split changes no trial."""
    if os.environ.get("BIMLOC_BENCH_MERGE"):
        return merge()
    only = os.environ.get("BIMLOC_BENCH_MODELS", "").split(",") if os.environ.get("BIMLOC_BENCH_MODELS") \
        else None
    part = os.environ.get("BIMLOC_BENCH_PART")
    results, big = [], None

    def save():
        if part:
            PARTS.mkdir(parents=True, exist_ok=True)
            (PARTS / f"{part}.json").write_text(json.dumps({"models": results, "one_million": big},
                                                           default=str))
        else:
            report(results, big)

    with tempfile.TemporaryDirectory() as tmp:
        corridor = corridor_model(Path(tmp))
        if not only or "1M" in only:
            big = one_million(corridor, np.random.default_rng([2027, 99]))
            save()
        for k, name in enumerate(LABELS):
            if only and name.split(" ")[0] not in only:
                continue
            rng = np.random.default_rng([2027, k])
            if k == 0:
                results.append(run_model(name, corridor, rng))
            elif (IFC_DIR / f"{name}.ifc").exists():
                results.append(run_model(name, load_model(IFC_DIR / f"{name}.ifc"), rng))
            else:
                print(f"skip {name}: {IFC_DIR / name}.ifc not found")
            save()


def merge():
    parts = [json.loads(f.read_text()) for f in sorted(PARTS.glob("*.json"))]
    results = sorted((r for p in parts for r in p["models"]), key=lambda r: LABELS.index(r["model"]))
    big = next(p["one_million"] for p in parts if p["one_million"])
    report(results, big)


def report(results, big):
    """Write the section with the models done so far (the run is long on a shared machine)."""
    rows = table_rows(results)
    t = big["timings_s"]
    table = "\n".join([
        DESCRIPTION + " Walks from `bench/align_world.py`: raycast omnidirectional scans (3° × 4° rays, 10 m "
        "range, 1 cm noise) every 0.6 m along a random path (≤ 40 m) on a random walkable storey, furniture "
        "boxes not in the BIM, floor points removed; moved by a random heading, ≤ 20 m horizontal offset, "
        "≤ 1 m height, ≤ 0.3° tilt. " + SUCCESS,
        "",
        *TABLE_HEAD,
        *rows,
        "",
        f"- 1,000,000-point cloud (corridor building walk, {big['scan_points_unique']:,} distinct scan "
        "points "
        f"resampled): **{big['cpu_s']:.1f} s CPU**, {big['wall_s']:.1f} s wall at load "
        f"{big['load'][0]:.1f} (features {t['features']:.1f} s, plan search {t['plan_search']:.1f} s, "
        f"hypothesis ICP {t['icp_hypotheses']:.1f} s, refinement {t['refine']:.1f} s, wall times); error "
        f"{big['err_m'] * 100:.1f} cm, {big['err_deg']:.2f}°, ambiguous: {big['ambiguous']}.",
    ])
    write_section("align_global", "Global alignment without picks (gravity-aware)", table,
                  {"models": results, "one_million": big, "trials_per_model": TRIALS})
    print(table)


if __name__ == "__main__":
    main()
