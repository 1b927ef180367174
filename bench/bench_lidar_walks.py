"""LiDAR localization where the BIM is incomplete: walks through a simulated office storey
(``lidar/office.py``: 518 elements, 55 k triangles, map at 100 points/m²) with the as-built switches
moved-wall, furniture, people and missing-floor (and missing-ceiling in a second walk), a 2 s gap variant
and an Ouster-style 64-beam sensor. Per walk, in one run: this tracker (``lidar.pipeline.localize``, with
deviations), open3d's plain point-to-plane loop, small_gicp (plane ICP, GICP) and KISS-ICP (odometry,
no map), as in ``bench_lidar`` (whose docstring says how the optional packages are installed beside the
venv in out/bench-pkgs). Also the map cache: a model's map built once, read back on the second run.

Times per scan: wall and CPU (``time.process_time``) with the load average; on this shared 2-core machine
the CPU figure is the one to judge. Scans are simulated once and kept in out/bench-cache.
"""

from __future__ import annotations

import os
import pickle
import sys
import time

import numpy as np

from bench.bench_lidar import BENCH_PKGS, run_kiss_icp, run_open3d, run_small_gicp
from bench.common import ROOT, write_section

CACHE = ROOT / "out" / "bench-cache"
OURS = "bimloc"
MOVED_WALL_XY = (6.5, -3.2)  # the moved partition's centre (lidar.office)
SWITCHES = ("moved-wall", "furniture", "people", "missing-floor")


def _office_map(switches):
    from bimloc_addon.lidar.map import ElementInfo, map_from_mesh
    from bimloc_addon.lidar.office import ELEVATION, office_storey

    v, f, fe, el = office_storey(switches, bim=True)
    info = {i: ElementInfo(i, g, c, "Ground floor", n) for i, (n, c, g) in el.items()}
    m = map_from_mesh(
        v, f, fe, info, 100.0, source="office storey", storey_elevations={"Ground floor": ELEVATION}
    )
    return m, len(f), len(el)


def _scans(switches, gap=None, beams="vlp16", n_scans=None):
    from bimloc_addon.lidar.office import simulate_office

    CACHE.mkdir(parents=True, exist_ok=True)
    full = None if beams == "vlp16" else n_scans  # VLP-16 walks are simulated whole and cut
    path = CACHE / f"office-{'-'.join(switches)}-{gap}-{beams}-{full}.pkl"
    if path.is_file():
        ts, gt, scans = pickle.loads(path.read_bytes())
    else:
        ts, gt, scans = simulate_office(switches, gap=gap, beams=beams, n_scans=full)
        path.write_bytes(pickle.dumps((ts, gt, scans)))
    return ts[:n_scans], gt[:n_scans], scans[:n_scans]


def _accuracy(ts, gt, poses, ok=None, moved_xy=MOVED_WALL_XY):
    from bimloc_addon.transforms import rotation_error_rad

    ok = np.ones(len(ts), dtype=bool) if ok is None else ok
    err = np.linalg.norm(poses[:, :3, 3] - gt[:, :3, 3], axis=1)
    rot = np.degrees([rotation_error_rad(a[:3, :3], b[:3, :3]) for a, b in zip(poses, gt, strict=True)])
    dist = np.linalg.norm(gt[:, :2, 3] - np.asarray(moved_xy)[:2], axis=1)
    near = dist < dist.min() + 2.0
    jumps = np.r_[0.0, np.linalg.norm(np.diff(poses[:, :3, 3] - gt[:, :3, 3], axis=0), axis=1)]
    return {
        "ate_trans_rmse_m": float(np.sqrt(np.mean(err[ok] ** 2))),
        "ate_trans_max_m": float(err[ok].max()),
        "ate_rot_rmse_deg": float(np.sqrt(np.mean(rot[ok] ** 2))),
        "max_jump_near_moved_wall_m": float(jumps[near & ok].max()) if (near & ok).any() else float("nan"),
    }


def run_ours(bim_map, ts, gt, scans, T0=None, moved_guids=None):
    from bimloc_addon.lidar.pipeline import localize
    from bimloc_addon.transforms import make_pose, rotvec_to_matrix

    if T0 is None:
        T0 = gt[0] @ make_pose(
            rotvec_to_matrix([0.0, 0.0, np.deg2rad(2.0)]), [0.15, -0.13, 0.0]
        )  # rough init
    res = localize(bim_map, scans, init_pose=T0)
    states = np.array([r.state for r in res.reports])
    localized = states != "lost"
    poses = np.repeat(gt[:1], len(ts), axis=0).copy()
    poses[localized] = res.trajectory.poses
    for k in range(1, len(ts)):  # a lost scan keeps the previous pose in the accuracy figures
        if not localized[k]:
            poses[k] = poses[k - 1]
    err = np.linalg.norm(poses[:, :3, 3] - gt[:, :3, 3], axis=1)
    tracked = states == "tracking"
    search = np.array([r.recovery == "search" for r in res.reports])
    cpu = np.array([r.cpu_ms for r in res.reports])
    dev = res.deviations
    extra = {
        "states": {s: int((states == s).sum()) for s in ("tracking", "degraded", "recovered", "lost")},
        "max_err_tracking_m": float(err[tracked].max()) if tracked.any() else None,
        "max_err_degraded_m": float(err[states == "degraded"].max())
        if (states == "degraded").any()
        else None,
        "search_cpu_ms_max": float(cpu[1:][search[1:]].max()) if search[1:].any() else None,
        "search_cpu_ms_median": float(np.median(cpu[1:][search[1:]])) if search[1:].any() else None,
        "losses": res.losses(),
        "constraints": res.constraints(),
        "not_in_bim_surfaces": res.surfaces,
        "deviating_elements": [
            {"name": e["name"], "guid": e["guid"], "offset_m": e["offset_m"], "offset": e["offset"]}
            for e in dev["elements"]
        ],
        "not_in_bim_clusters": len(dev["not_in_bim"]),
    }
    wall = np.array([r.time_ms for r in res.reports]) / 1e3
    return poses, wall[1:], cpu[1:] / 1e3, extra, localized


def _ifc_walks() -> dict:
    """``synth --preset walk`` scenes under out/walks/*/ (or $BIMLOC_WALKS): (map, ts, gt, scans, init,
    moved centre, moved guids, gap scans)."""
    import json
    from pathlib import Path

    from bimloc_addon.formats.trajectory import read_tum
    from bimloc_addon.lidar.map import map_from_model
    from bimloc_addon.lidar.pipeline import open_sequence

    root = Path(os.environ.get("BIMLOC_WALKS", ROOT / "out" / "walks"))
    out = {}
    for man in sorted(root.glob("*/manifest.json")):
        d = man.parent
        if not (d / "scans.txt").is_file():
            continue
        m = json.loads(man.read_text())
        gt = read_tum(d / "scans_gt.txt")
        scans = list(open_sequence(d / "scans.txt")[0])
        moved = [x for x in m.get("deviations", []) if x.get("kind") == "moved"]
        gap = list(open_sequence(d / "scans_gap.txt")[0]) if (d / "scans_gap.txt").is_file() else None
        out[m["model"]["source_name"] if "source_name" in m.get("model", {}) else d.name] = (
            map_from_model(d / "model.ifc", density_pts_m2=100.0),
            gt.timestamps,
            gt.poses,
            scans,
            read_tum(d / "scans_init.txt").poses[0],
            moved[0]["planned_center_m"] if moved else gt.poses[len(gt) // 2][:3, 3],
            [x["guid"] for x in moved],
            gap,
            m.get("as_built", {}).get("switches", []),
        )
    return out


def _methods(bim_map, ts, gt, scans, T0, compare: bool) -> dict:
    """Method name -> a call that tracks the walk: ours, and with ``compare`` the others."""
    methods = {OURS: lambda: run_ours(bim_map, ts, gt, scans, T0)}
    if compare:
        methods["open3d point-to-plane loop"] = lambda: run_open3d(bim_map, scans, gt[0])
        try:
            import small_gicp  # noqa: F401

            for kind in ("PLANE_ICP", "GICP"):
                methods[f"small_gicp {kind}"] = lambda k=kind: run_small_gicp(bim_map, scans, gt[0], k)
        except ImportError:
            pass
        try:
            import kiss_icp  # noqa: F401

            methods["KISS-ICP (odometry, no map)"] = lambda: run_kiss_icp(scans, gt[0])
        except ImportError:
            pass
    return methods


def _measure(mname, fn, ts, gt, moved_xy, moved_guids, label: str) -> tuple[str, dict]:
    """One method on one walk: its table row and figures."""
    print(f"  {label}: {mname} ...", flush=True)
    load = os.getloadavg()[0]
    out = fn()
    poses, wall, cpu = out[:3]
    extra = out[3] if len(out) > 3 else {}
    ok = out[4] if len(out) > 4 else None
    acc = _accuracy(ts, gt, poses, ok, moved_xy)
    m = {
        **acc,
        "median_wall_ms": 1e3 * float(np.median(wall)),
        "median_cpu_ms": 1e3 * float(np.median(cpu)),
        "p95_cpu_ms": 1e3 * float(np.percentile(cpu, 95)),
        "load_1min": load,
        **extra,
    }
    if extra:
        m["false_deviations"] = [
            e["name"]
            for e in extra["deviating_elements"]
            if moved_guids is not None and e["guid"] not in moved_guids
        ]
    st = extra.get("states")
    mt = extra.get("max_err_tracking_m")
    row = (
        f"| {mname} | {m['median_cpu_ms']:.1f} | {m['p95_cpu_ms']:.1f} | {m['median_wall_ms']:.1f} | "
        f"{load:.1f} | {acc['ate_trans_rmse_m']:.4f} | {acc['ate_trans_max_m']:.3f} | "
        f"{acc['ate_rot_rmse_deg']:.3f} | {acc['max_jump_near_moved_wall_m']:.3f} | "
        + (
            f"{st['tracking']}/{st['degraded']}/{st['recovered']}/{st['lost']} | "
            f"{'–' if mt is None else f'{mt:.3f}'} |"
            if st
            else "– | – |"
        )
    )
    return row, m


def _compare_all(walks: dict) -> dict:
    """{label: (rows, figures)} for walks {label: (map, ts, gt, scans, T0, moved_xy, guids, compare)}.
    Ours runs on every walk before any other method, so that no thread pool another library left behind
    (OpenMP, TBB) spends CPU during our scans: measured so, ours took 37 instead of 23 ms CPU per scan."""
    out = {label: ([], {}) for label in walks}
    for phase in ("ours", "others"):
        for label, (bim_map, ts, gt, scans, T0, moved_xy, guids, compare) in walks.items():
            for mname, fn in _methods(bim_map, ts, gt, scans, T0, compare).items():
                if (mname == OURS) == (phase == "ours"):
                    row, fig = _measure(mname, fn, ts, gt, moved_xy, guids, label)
                    out[label][0].append(row)
                    out[label][1][mname] = fig
    return out


HEADER = (
    "| method | median CPU ms/scan | p95 CPU ms | median wall ms | load | ATE trans RMSE m | "
    "ATE max m | ATE rot RMSE ° | max jump near the moved wall m | tracking/degraded/recovered/lost | "
    "max error of `tracking` scans m |\n|---|---|---|---|---|---|---|---|---|---|---|\n"
)


def _ours_line(name, ours, gap=None) -> str:
    dev = ", ".join(f"{e['name']} {e['offset_m']:.3f} m" for e in ours["deviating_elements"]) or "none"
    surf = (
        ", ".join(
            f"{s['kind']} at {s['z_m']:.3f} m ({s['height_from']}, from scan {s['first_scan']})"
            for s in ours["not_in_bim_surfaces"]
        )
        or "none"
    )
    loss = (
        "; ".join(
            f"gap {lo['gap_s']:.1f} s → recovered at scan {lo['recovered_at']} by {lo['recovery']}, "
            f"lost scans {lo['lost_scans']}"
            for lo in ours["losses"]
        )
        or "no loss"
    )
    srch = (
        f"; search CPU per recovered scan: median {ours['search_cpu_ms_median']:.0f} ms, "
        f"max {ours['search_cpu_ms_max']:.0f} ms"
        if ours["search_cpu_ms_max"] is not None
        else ""
    )
    fd = ours.get("false_deviations")
    return (
        f"- {name}: deviating elements reported: {dev}"
        + ("" if fd is None else f" (false: {len(fd)})")
        + f"; not-in-BIM surfaces: {surf}; not-in-BIM clusters: {ours['not_in_bim_clusters']}; {loss}{srch}"
        + ("" if gap is None else f"; 2 s gap variant: {gap}")
        + "."
    )


def _gap_figure(bim_map, gt_all_ts, gt_all, gap_scans, T0) -> str:
    ts = np.array([s.timestamp for s in gap_scans])
    idx = np.searchsorted(gt_all_ts, ts - 1e-6)
    poses, wall, cpu, extra, ok = run_ours(bim_map, ts, gt_all[idx], gap_scans, T0)
    lo = [x for x in extra["losses"] if x["gap_s"]]
    if not lo:
        return "no gap found in the stream"
    lo = lo[0]
    first = int(np.searchsorted(ts, lo["from_t"] + lo["gap_s"] - 1e-6))
    err = np.linalg.norm(poses[:, :3, 3] - gt_all[idx][:, :3, 3], axis=1)
    after = err[lo["recovered_at"] :] if lo["recovered_at"] is not None else np.array([np.nan])
    return (
        f"gap {lo['gap_s']:.1f} s, recovered "
        f"{'never' if lo['recovered_at'] is None else lo['recovered_at'] - first}"
        f" scans after it by {lo['recovery']}, max error after {np.nanmax(after):.3f} m, search CPU "
        f"{extra['search_cpu_ms_max'] or 0:.0f} ms"
    )


def main():
    if BENCH_PKGS.is_dir() and str(BENCH_PKGS) not in sys.path:
        sys.path.append(str(BENCH_PKGS))
    quick = os.environ.get("BIMLOC_BENCH_QUICK")
    data, tables, lines = {"walks": {}, "load_start": os.getloadavg()}, [], []
    ifc = _ifc_walks()
    gap_figs = {}
    for name, (map_, ts, gt, _, T0, *_, gap, _) in ifc.items():  # ours alone, first
        try:
            gap_figs[name] = _gap_figure(map_, ts, gt, gap, T0) if gap else None
        except Exception as exc:  # noqa: BLE001 (a figure, not the run)
            gap_figs[name] = f"not measured ({type(exc).__name__}: {exc})"
    n_cmp = 150 if quick else 300
    office = {
        f"office, moved-wall+furniture+people+missing-floor (first {n_cmp} scans)": (
            SWITCHES,
            None,
            "vlp16",
            True,
        ),
        "office, + missing-ceiling": ((*SWITCHES, "missing-ceiling"), None, "vlp16", False),
        "office, 2 s gap (t = 20–22 s)": (SWITCHES, (20.0, 22.0), "vlp16", False),
        "office, Ouster-style 64 beams (first 60 scans)": (SWITCHES, None, "os64", False),
    }
    if os.environ.get("BIMLOC_BENCH_NO_OFFICE"):
        office = {}
    if quick:  # the long office walks (missing ceiling, the gap) only in a full run
        office = {k: v for k, v in office.items() if v[3] or v[2] == "os64"}
    from bimloc_addon.lidar.office import MOVED_WALL

    walks, office_info = {}, {}
    for name, (map_, ts, gt, scans, T0, moved, guids, _gap, _sw) in ifc.items():
        walks[name] = (map_, ts, gt, scans, T0, moved, guids, True)
    for name, (sw, gap, beams, compare) in office.items():
        n = 60 if beams == "os64" else (n_cmp if compare else None)
        bim_map, n_tri, n_el = _office_map(sw)
        ts, gt, scans = _scans(sw, gap, beams, n)
        guids = [i.guid for i in bim_map.elements.values() if i.name == MOVED_WALL]
        walks[name] = (bim_map, ts, gt, scans, None, MOVED_WALL_XY, guids, compare)
        office_info[name] = (n_tri, n_el)
    results = _compare_all(walks)
    for name, (map_, _ts, _gt, scans, *_rest) in walks.items():
        rows, figs = results[name]
        pts = float(np.mean([len(x) for x in scans]))
        if name in ifc:
            sw = ifc[name][8]
            data["walks"][name] = {"n_scans": len(scans), "switches": sw, "methods": figs,
                                   "gap": gap_figs[name]}
            tables.append(
                f"**`synth --preset walk` through {name}** (as built: {', '.join(sw)}; {len(scans)} scans, "
                f"{pts:.0f} points each; map {len(map_.points)} points at 100/m²)\n\n" + HEADER
                + "\n".join(rows)
            )
            lines.append(_ours_line(name, figs[OURS], gap_figs[name]))
        else:
            n_tri, n_el = office_info[name]
            data["walks"][name] = {"n_scans": len(scans), "points_per_scan": pts, "triangles": n_tri,
                                   "elements": n_el, "map_points": len(map_.points), "methods": figs}
            tables.append(
                f"**{name}** ({len(scans)} scans, {pts:.0f} points each; map {len(map_.points)} points "
                f"from {n_tri} triangles, {n_el} elements)\n\n" + HEADER + "\n".join(rows)
            )
            lines.append(_ours_line(name, figs[OURS]))
    cache = _cache_figures()
    data["map_cache"] = cache
    md = (
        "\n\n".join(tables)
        + "\n\nOurs per walk:\n"
        + "\n".join(lines)
        + f"\n\nMap cache (`lidar.map.map_from_model`, {cache['model']}, 100 points/m², "
        f"{cache['points']} points): "
        f"first run {cache['build_wall_s']:.1f} s wall / {cache['build_cpu_s']:.1f} s CPU "
        f"(triangulate, sample, "
        f"write), second run {cache['load_wall_s']:.2f} s wall / {cache['load_cpu_s']:.2f} s CPU to read it, "
        f"+ {cache['tree_wall_s']:.2f} s wall / {cache['tree_cpu_s']:.2f} s CPU for the storey's k-d tree "
        f"(load {cache['load']:.1f}).\n\n" + " ".join(NOTES.split()) + " " + " ".join(NOTES_WALK.split())
    )
    write_section(
        "lidar_walks", "LiDAR localization with an incomplete BIM (walks: real IFCs, office storey)", md, data
    )
    print(md)


NOTES_WALK = """Real-IFC walks: `synth --preset walk` (helper 11w's preset: VLP-16 on a trolley 1.2 m above
the floor, 10 Hz, route through the storey past the moved wall; `scans_init.txt` as the initial pose for
ours, the true first pose for the others), generated here with `write_walk(..., keyframes=1,
degenerate=False, as_built=[moved-wall, furniture, people, missing-floor])`; maps from each `model.ifc`
at 100 points/m² through the map cache. "false" counts reported elements that the manifest did not move."""


NOTES = """Simulated VLP-16 (16 beams ±15°, 0.2°, 3 cm noise, 10 Hz) or an Ouster-style 64-beam pattern
(±16.6°, 2048 azimuths) raycast in the AS-BUILT office (`lidar/office.py`): partition S2 moved 0.5 m,
four crates/shelves not in the BIM, three people walking in the corridor, the floor slab (and in the
second walk the ceiling slab) missing from the BIM but present in the world; the map is the PLANNED
storey without them. The walk leaves a room, passes the moved wall, walks 43 m along the corridor between
the rooms and 18 m between plain walls. Ours starts 0.2 m / 2° off the true first pose; the others at the
true first pose. A scan a tracker declares lost keeps the previous pose in the ATE columns of the other
methods; ours: ATE over the localized scans. States: `tracking` (all six directions constrained by the
map), `degraded` (some held by the prediction, reported with its sigma), `recovered`, `lost`. Times:
per scan, excluding the first, CPU time of the process; the machine is shared (load column)."""


def _cache_figures() -> dict:
    import shutil
    import tempfile
    from pathlib import Path

    from bimloc_addon.lidar.map import map_from_model

    src = ROOT.parent / "shared" / "data" / "ifc" / "duplex.ifc"
    with tempfile.TemporaryDirectory() as tmp:
        model = Path(tmp) / src.name
        shutil.copy(src, model)
        out = {"model": src.name, "load": os.getloadavg()[0]}
        for k in ("build", "load"):
            w, c = time.perf_counter(), time.process_time()
            m = map_from_model(model, 100.0)
            out[f"{k}_wall_s"], out[f"{k}_cpu_s"] = time.perf_counter() - w, time.process_time() - c
            out[f"{k}_hit"] = m.cache["hit"]
        w, c = time.perf_counter(), time.process_time()
        m.submap(m.storey_at(m.storey_elevations.get("Level 1", 0.0) + 1.3))
        out["tree_wall_s"], out["tree_cpu_s"] = time.perf_counter() - w, time.process_time() - c
        out["points"] = len(m.points)
    return out


if __name__ == "__main__":
    main()
