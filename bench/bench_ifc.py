"""IFC import into Blender vs ifcopenshell's geometry iterator alone, and map sampling throughput.

Each measurement runs in its own process (``python -m bench.bench_ifc --worker MODE FILE``) so that its
peak memory is its own: the kernel's peak-RSS mark (VmHWM) is reset through /proc/self/clear_refs just
before the work and read after it; peak MB = that mark minus the resident size before the work.
Times are CPU seconds of the whole process (``time.process_time``: all threads, so the iterator's worker
threads count) because the machine is shared; wall seconds and the 1-minute load average are recorded
beside them. Large models: ``synth --preset large --storeys N`` (620 products per storey).
"""

from __future__ import annotations

import itertools
import json
import multiprocessing
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import RESULTS, ROOT, write_section

SHARED_IFC = ROOT.parent / "shared" / "data" / "ifc"
LARGE_STOREYS = 34  # synth --preset large: 21,080 products
SCALING_STOREYS = (2, 8, 34, 81, 162)  # 1,240 ... 100,440 products
IMPORT_MODES = ("import", "import_merged", "reimport", "reimport_merged")


def _status_kb(field: str) -> int | None:
    try:
        m = re.search(rf"^{field}:\s+(\d+) kB", Path("/proc/self/status").read_text(), re.M)
    except OSError:
        return None
    return int(m.group(1)) if m else None


class Meter:
    """CPU and wall seconds, load average and peak memory of one block of work in this process."""

    def __enter__(self):
        try:
            Path("/proc/self/clear_refs").write_text("5")  # reset the peak-RSS mark (Linux >= 4.0)
            self.hwm = True
        except OSError:
            self.hwm = False
        self.rss0 = _status_kb("VmRSS") or 0
        self.maxrss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        self.load0 = os.getloadavg()[0]
        self.cpu0, self.wall0 = time.process_time(), time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.cpu_s = time.process_time() - self.cpu0
        self.wall_s = time.perf_counter() - self.wall0
        self.load = (self.load0 + os.getloadavg()[0]) / 2
        if self.hwm:
            self.peak_mb = ((_status_kb("VmHWM") or 0) - self.rss0) / 1024.0
        else:  # ru_maxrss is a process high-water mark: only growth above the earlier peak shows
            self.peak_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - self.maxrss0) / 1024.0

    def result(self) -> dict:
        return {"cpu_s": self.cpu_s, "wall_s": self.wall_s, "load": self.load,
                "peak_mb": max(0.0, self.peak_mb)}


def worker(mode: str, path: str) -> dict:
    """One measurement in this process: {"cpu_s", "wall_s", "load", "peak_mb", ...}."""
    import ifcopenshell
    import ifcopenshell.geom
    import ifcopenshell.util.element  # noqa: F401
    import ifcopenshell.util.unit
    import numpy as np  # noqa: F401

    from bimloc_addon.bim import model as bim_model

    # The same warm-up for every mode: the file in the page cache, ifcopenshell's schema and lazily
    # imported modules loaded (as in a Blender session that has read an IFC before).
    warm = ifcopenshell.open(path)
    bim_model.select_body_products(warm, bim_model.DEFAULT_EXCLUDE)
    ifcopenshell.util.unit.calculate_unit_scale(warm)
    del warm
    extra = {}
    if mode in IMPORT_MODES:
        import bpy

        from bimloc_addon.blender_bridge import blender_layer

        session_cls = blender_layer().operators.import_ifc.ImportSession
        scene = bpy.data.scenes.new("bench")
        merged = mode.endswith("_merged")
        if mode.startswith("reimport"):
            session_cls(scene, path, merge_per_storey=merged).run()  # the first import, not measured
        with Meter() as meter:
            report = session_cls(scene, path, merge_per_storey=merged).run()
        extra = {
            "objects": report["objects_created"] + report["objects_updated"],
            "updated": report["objects_updated"],
            "meshes": report["meshes"],
            "failures": len(report["failures"]),
            "products_with_body": report["products_with_body"],
            "stages_wall_s": report["timings_s"],
            "stages_cpu_s": report.get("cpu_s", {}),
        }
    elif mode == "iterator":
        with Meter() as meter:  # opening counts (no importer can skip it); repair and product list do not
            f = ifcopenshell.open(path)
            t_open = time.process_time() - meter.cpu0
            bim_model.repair_derived_placeholders(f, path)
            products, _ = bim_model.select_body_products(f, bim_model.DEFAULT_EXCLUDE)
            t_skip = time.process_time()
            settings = ifcopenshell.geom.settings()
            settings.set("use-world-coords", False)
            settings.set("weld-vertices", True)
            it = ifcopenshell.geom.iterator(settings, f, multiprocessing.cpu_count(), include=products)
            n = 0
            if it.initialize():
                while True:
                    it.get()
                    n += 1
                    if not it.next():
                        break
            t_skip = t_skip - meter.cpu0 - t_open
        meter.cpu_s -= t_skip
        extra = {"shapes": n, "open_cpu_s": t_open, "not_counted_cpu_s": t_skip}
    elif mode == "map":
        from bimloc_addon.bim.sampling import DEFAULT_DENSITY_PTS_PER_M2, build_map

        model = bim_model.load_model(path)
        build_map(model, density_pts_per_m2=1.0)  # warm-up: open3d import, BVH code paths
        with Meter() as meter:
            m = build_map(model, density_pts_per_m2=DEFAULT_DENSITY_PTS_PER_M2)
        t1 = time.perf_counter()
        m_all = build_map(model, density_pts_per_m2=DEFAULT_DENSITY_PTS_PER_M2, drop_hidden=False)
        extra = {
            "points": len(m.points),
            "points_per_s": len(m.points) / meter.wall_s,
            "points_no_hidden_removal": len(m_all.points),
            "points_per_s_no_hidden_removal": len(m_all.points) / (time.perf_counter() - t1),
        }
    else:
        raise SystemExit(f"unknown mode {mode}")
    return {**meter.result(), **extra}


def _run_worker(mode: str, path: Path, timeout_s: float = 1800) -> dict:
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="bimloc-bench-"))
    out = subprocess.run(
        [sys.executable, "-m", "bench.bench_ifc", "--worker", mode, str(path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
    )
    if out.returncode != 0:
        raise RuntimeError(f"worker {mode} {path.name} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _best(mode: str, path: Path, repeat: int) -> dict:
    """The run with the least CPU time of ``repeat`` fresh processes (others' load only adds time)."""
    runs = [_run_worker(mode, path) for _ in range(repeat)]
    best = min(runs, key=lambda r: r["cpu_s"])
    best["cpu_s_runs"] = [r["cpu_s"] for r in runs]
    return best


def large_model(storeys: int) -> Path:
    """``synth --preset large --storeys N`` written once into the temp folder (reused by later runs)."""
    from bimloc_addon.synth.presets import generate

    out = Path(tempfile.gettempdir()) / f"bimloc-bench-large-{storeys}"
    if not (out / "manifest.json").exists():
        generate("large", out, storeys=storeys)
    return out / "model.ifc"


def _ratio(r: dict, it: dict) -> float:
    return r["cpu_s"] / it["cpu_s"]


def _plot(scaling: list[dict], out: Path) -> bool:
    """CPU time and peak memory against product count (log-log), written to ``out``; False without
    matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    n = [r["products"] for r in scaling]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for key, label in (("iterator", "ifcopenshell iterator"), ("import", "import, object per product"),
                       ("import_merged", "import, merged per storey")):
        a.plot(n, [r[key]["cpu_s"] for r in scaling], "o-", label=label)
        b.plot(n, [r[key]["peak_mb"] for r in scaling], "o-", label=label)
    a.plot(n, [1.5 * r["iterator"]["cpu_s"] for r in scaling], "k--", lw=0.8, label="1.5x iterator")
    for ax, ylabel in ((a, "CPU seconds"), (b, "peak memory above start, MB")):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("products (synth --preset large --storeys N)")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", lw=0.3)
    a.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    return True


SEQUENTIAL_PAIRS = 6  # the large model alone, alternating import and iterator (the goal's file)
PARALLEL = 4  # workers at once: on a shared machine, more of its CPU for the benchmark (CPU times stand)


def _measure_all(jobs: list[tuple[str, Path]]) -> dict:
    """{(mode, path, k): result} of every job, run PARALLEL at a time in fresh processes."""
    from concurrent.futures import ThreadPoolExecutor

    keys = list(jobs)
    with ThreadPoolExecutor(PARALLEL) as pool:
        results = list(pool.map(lambda job: _run_worker(job[0], job[1]), [(m, p) for m, p, _ in keys]))
    return dict(zip(keys, results, strict=True))


def _least(results: dict, mode: str, path: Path, repeat: int) -> dict:
    runs = [results[(mode, path, k)] for k in range(repeat)]
    best = dict(min(runs, key=lambda r: r["cpu_s"]))
    best["cpu_s_runs"] = [r["cpu_s"] for r in runs]
    return best


def main():
    files = [(p, "shared data") for p in sorted(SHARED_IFC.glob("*.ifc"))] if SHARED_IFC.is_dir() else []
    files.append((large_model(LARGE_STOREYS), f"synth --preset large ({LARGE_STOREYS} storeys)"))
    scaling_paths = [(n, large_model(n)) for n in SCALING_STOREYS]
    # Fresh processes; the least CPU time counts. Two runs where noise matters most (the files that take a
    # fraction of a second, and the large model the goal is about), one for the slow files.
    repeats = {p: 2 if p.stat().st_size < 500_000 or p.parent != SHARED_IFC else 1 for p, _ in files}
    jobs = [(m, p, k) for p, _ in files for m in ("iterator", *IMPORT_MODES) for k in range(repeats[p])]
    jobs += [(m, p, 0) for n, p in scaling_paths if n != LARGE_STOREYS
             for m in ("iterator", "import", "import_merged")]
    jobs.sort(key=lambda j: -j[1].stat().st_size)  # the longest first
    print(f"  {len(jobs)} runs, {PARALLEL} at a time", flush=True)
    results = _measure_all(jobs)
    data: dict = {"files": {}, "scaling": [], "parallel_workers": PARALLEL}
    for path, origin in files:
        it = _least(results, "iterator", path, repeats[path])
        res = {mode: _least(results, mode, path, repeats[path]) for mode in IMPORT_MODES}
        name = path.name if path.parent == SHARED_IFC else f"large ({res['import']['products_with_body']})"
        data["files"][name] = {"origin": origin, "iterator": it, **res,
                               "ratios": {m: _ratio(r, it) for m, r in res.items()}}
    for storeys, path in scaling_paths:
        rep = repeats[path] if storeys == LARGE_STOREYS else 1
        row = {"storeys": storeys, **{m: _least(results, m, path, rep)
                                      for m in ("iterator", "import", "import_merged")}}
        row["products"] = row["import"]["products_with_body"]
        data["scaling"].append(row)
    large = files[-1][0]
    print(f"  {SEQUENTIAL_PAIRS} sequential import/iterator pairs of the large model", flush=True)
    data["large_sequential"] = [{"import": _run_worker("import", large)["cpu_s"],
                                 "iterator": _run_worker("iterator", large)["cpu_s"]}
                                for _ in range(SEQUENTIAL_PAIRS)]
    render(data)


def _sequential_line(pairs: list[dict]) -> str:
    """The large model's import/iterator ratio with one process at a time (see SEQUENTIAL_PAIRS)."""
    if not pairs:
        return ""
    r = sorted(p["import"] / p["iterator"] for p in pairs)
    best = min(p["import"] for p in pairs) / min(p["iterator"] for p in pairs)
    return (f"\n\nThe large model once more, one process at a time (import, then the iterator, "
            f"{len(pairs)} pairs, less noisy than 4 workers at once): "
            f"ratio median **{statistics.median(r):.2f}x** (pairs {r[0]:.2f}-{r[-1]:.2f}x, least CPU of each "
            f"{best:.2f}x).")


def render(data: dict) -> None:
    """Write the BENCHMARKS.md section (and the plot) from measured ``data``."""
    ratio_rows, cost_rows, scale_rows = [], [], []
    for name, d in data["files"].items():
        it, res = d["iterator"], {m: d[m] for m in IMPORT_MODES}
        imp = res["import"]
        ratio_rows.append(
            f"| {name} | {imp['products_with_body']} | {imp['meshes']} | {it['cpu_s']:.3f} | "
            + " | ".join(f"{res[m]['cpu_s']:.3f} ({_ratio(res[m], it):.2f}x)" for m in IMPORT_MODES) + " |")
        cost_rows.append(
            f"| {name} | {it['wall_s']:.2f} | {imp['wall_s']:.2f} | {res['import_merged']['wall_s']:.2f} | "
            f"{it['load']:.1f} / {imp['load']:.1f} | {it['peak_mb']:.0f} | {imp['peak_mb']:.0f} | "
            f"{res['import_merged']['peak_mb']:.0f} | {res['reimport']['peak_mb']:.0f} |")
    for row in data["scaling"]:
        it = row["iterator"]
        scale_rows.append(
            f"| {row['products']} | {it['cpu_s']:.2f} | {row['import']['cpu_s']:.2f} "
            f"({_ratio(row['import'], it):.2f}x) | {row['import_merged']['cpu_s']:.2f} "
            f"({_ratio(row['import_merged'], it):.2f}x) | {it['wall_s']:.1f} / "
            f"{row['import']['wall_s']:.1f} / "
            f"{row['import_merged']['wall_s']:.1f} | {it['load']:.1f} | {it['peak_mb']:.0f} | "
            f"{row['import']['peak_mb']:.0f} | {row['import_merged']['peak_mb']:.0f} |")
    plotted = _plot(data["scaling"], RESULTS / "ifc_scaling.png")
    over = [f"{name} {m.replace('_', ' ')} {_ratio(d[m], d['iterator']):.2f}x"
            for name, d in data["files"].items() for m in IMPORT_MODES if _ratio(d[m], d["iterator"]) > 1.5]
    over += [f"{row['products']} products {m.replace('_', ' ')} "
             f"{_ratio(row[m], row['iterator']):.2f}x"
             for row in data["scaling"] if row["storeys"] != LARGE_STOREYS
             for m in ("import", "import_merged") if _ratio(row[m], row["iterator"]) > 1.5]
    verdict = ("**Over 1.5x in this run: " + "; ".join(over) + ".**") if over else "Every ratio is <= 1.5x."
    map_rows = _previous_map_rows()  # map sampling is not re-measured here (see the note below the table)
    md = (
        "**CPU time** (`time.process_time`, all threads of the process) is what the goal is judged on: this "
        "2-core machine is shared with other jobs, so wall times (and CPU times, less so) are inflated by "
        "their load; the 1-minute load average during each run is listed. Every figure comes from a fresh "
        "process (`--worker`, 4 at a time), bpy and ifcopenshell already imported and warmed up on the "
        "same file; the "
        "least CPU time of 2 runs for IfcOpenHouse, SmallModel and the large model, 1 run for the others.\n\n"
        "- **iterator**: `ifcopenshell.open` + `ifcopenshell.geom.iterator` over the body products (same "
        "settings: local coordinates, welded vertices; same threads: all cores), every shape fetched. The "
        "in-memory repair (House.ifc) and the product list are done but not counted.\n"
        "- **import**: `ImportSession.run()` into a new scene: open, repair, product list, triangulate, "
        "meshes, objects, collections, links. **merged**: the same with merge per storey (one object per "
        "storey, `ifc_element` face attribute). **re-import**: a second import of the same file into the "
        "same scene, updating the objects in place by GlobalId.\n"
        "- Goal: import <= 1.5x the iterator's CPU time, per file.\n\n"
        "| file | body products | meshes | iterator CPU s | import CPU s | merged CPU s | re-import CPU s | "
        "re-import merged CPU s |\n|---|---|---|---|---|---|---|---|\n"
        + "\n".join(ratio_rows)
        + "\n\n" + verdict + _sequential_line(data.get("large_sequential", []))
        + "\n\nWhere the time goes beyond the iterator (per product, large model): the product list and "
        "spatial structure (attributes read by index, bodies decided once per shared "
        "IfcProductDefinitionShape), one record per shape (geometry id, placement buffer), the placements of "
        "all objects in one numpy operation, meshes written through `mesh.attributes` from one buffer each "
        "(`vertices`/`loops.foreach_set` go element by element: 20-150x slower in Blender 5.0) with "
        "`validate()` replaced by numpy checks, and merged storeys cut from one triangle soup built with one "
        "numpy operation per distinct geometry. With an object per product the floor is Blender's own "
        "per-object cost. `bpy.data.objects.new` keeps IDs sorted by name: bpy 5.0 compares the new name "
        "(case-insensitively) with every ID from the start of its 512-ID block, counted from the list's end, "
        "up to its place, each comparison as long as the two names' common prefix. Created in name order "
        "that is 511 comparisons, 75-170 us per object with `IfcClass/Name` names; the importer creates "
        "objects and meshes in an order that puts each one at its block's second ID "
        "(`operators/id_order.py`): ~11 us (up to ~25 us at 100k objects). Each object is linked to its "
        "collection as it is created (a new collection, not in the scene until the last step), and matrices "
        "are set per collection with `foreach_set` (location, Euler, scale). Measured alone at 21 k "
        "objects on bpy 5.0, Blender's floor per object is 11.4 us for `objects.new`, 2.5 us for five "
        "custom properties and 3.1 us for the link: ~0.37 s of the large model's import, against 75-80 "
        "us of iterator CPU per product. The importer's own Python on the main thread (product list and "
        "spatial index ~7 us, one record per shape ~7 us, ElementMesh list ~3 us, build plan and "
        "placements ~3 us, links ~3 us per product) is most of the rest. Re-import creates no objects and "
        "reuses unchanged meshes.\n\n"
        "Wall seconds, load and peak memory (VmHWM reset before the work, minus the resident size "
        "before it):\n\n| file | iterator wall s | import wall s | merged wall s | "
        "load (iterator / import) | "
        "iterator peak MB | import peak MB | merged peak MB | re-import peak MB |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
        + "\n".join(cost_rows)
        + "\n\nGrowth with the product count (`synth --preset large --storeys N`, 620 products and 41 "
        "distinct geometries per storey; one run each, the 21,080-product model the least of 2; all runs are "
        "in `cpu_s_runs` of bench/results/ifc.json):\n\n"
        "| products | iterator CPU s | import CPU s | "
        "merged CPU s | wall s (iterator / import / merged) | load | iterator peak MB | import peak MB | "
        "merged peak MB |\n|---|---|---|---|---|---|---|---|---|\n"
        + "\n".join(scale_rows)
        + ("\n\n![CPU time and peak memory against products](bench/results/ifc_scaling.png)" if plotted else
           "\n\n(matplotlib missing: no plot)")
        + "\n\nMap sampling (`build_map`, default 100 points/m², model already loaded, storey by storey, "
        "hidden-face removal by raycasting; wall seconds; **carried over from the 2026-12-12 run, not "
        "re-measured** (`bench.bench_ifc.map_main()` measures it)):\n\n| file | points | seconds | "
        "points/s | "
        "points/s without hidden-face removal |\n|---|---|---|---|---|\n"
        + "\n".join(map_rows)
    )
    write_section("ifc", "IFC import and BIM map sampling", md, data)


def _previous_map_rows() -> list[str]:
    """The map-sampling rows of the current BENCHMARKS.md section (kept when only import is measured)."""
    from bench.common import BENCHMARKS

    text = BENCHMARKS.read_text() if BENCHMARKS.exists() else ""
    section = text[text.find("<!-- bench:ifc -->"):text.find("<!-- /bench:ifc -->")]
    head = section.find("| file | points |")
    if head < 0:
        return []
    return list(itertools.takewhile(lambda ln: ln.startswith("|"), section[head:].splitlines()[2:]))


def map_main() -> list[str]:
    """Map sampling rows (duplex, FZK-Haus), each in a fresh process."""
    rows = []
    for name in ("AC20-FZK-Haus.ifc", "duplex.ifc"):
        m = _run_worker("map", SHARED_IFC / name)
        rows.append(f"| {name} | {m['points']} | {m['wall_s']:.2f} | {m['points_per_s']:,.0f} | "
                    f"{m['points_per_s_no_hidden_removal']:,.0f} |")
    return rows


if __name__ == "__main__":
    if sys.argv[1:] == ["--render"]:  # the section again from bench/results/ifc.json, nothing measured
        render(json.loads((RESULTS / "ifc.json").read_text()))
    elif len(sys.argv) == 4 and sys.argv[1] == "--worker":
        print(json.dumps(worker(sys.argv[2], sys.argv[3])))
    else:
        main()
