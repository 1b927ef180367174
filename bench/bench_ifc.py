"""IFC import into Blender vs ifcopenshell's geometry iterator alone, and map sampling throughput.

Each measurement runs in its own process (``python -m bench.bench_ifc --worker MODE FILE``) so that its
peak memory is its own: the kernel's peak-RSS mark (VmHWM) is reset through /proc/self/clear_refs just
before the work and read after it; peak MB = that mark minus the resident size before the work.
Times are CPU seconds of the whole process (``time.process_time``: all threads, so the iterator's worker
threads count) because the machine is shared; wall seconds and the 1-minute load average are recorded
beside them. Large models: ``synth --preset large --storeys N`` (620 products per storey).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import ROOT, RESULTS, write_section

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
        return {"cpu_s": self.cpu_s, "wall_s": self.wall_s, "load": self.load, "peak_mb": max(0.0, self.peak_mb)}


def worker(mode: str, path: str) -> dict:
    """One measurement in this process: {"cpu_s", "wall_s", "load", "peak_mb", ...}."""
    import ifcopenshell
    import ifcopenshell.geom
    import numpy as np  # noqa: F401

    from bimloc_addon.bim import model as bim_model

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
        f = ifcopenshell.open(path)
        bim_model.repair_derived_placeholders(f, path)  # so House.ifc's iterator does the same work
        products, _ = bim_model.select_body_products(f, bim_model.DEFAULT_EXCLUDE)
        del f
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
    from bimloc_addon.synth.cli import generate

    out = Path(tempfile.gettempdir()) / f"bimloc-bench-large-{storeys}"
    if not (out / "manifest.json").exists():
        generate("large", out, storeys=storeys)
    return out / "model.ifc"


def main():
    tmp = Path(tempfile.mkdtemp(prefix="bimloc-bench-ifc-"))
    files = [(p, "shared data") for p in sorted(SHARED_IFC.glob("*.ifc"))] if SHARED_IFC.is_dir() else []
    files.append(large_model(tmp))
    rows, merged_rows, data = [], [], {"files": {}}
    for path, origin in files:
        print(f"  {path.name} ({origin})", flush=True)
        it = _run_worker("iterator", path)
        imp = _run_worker("import", path)
        ratio = imp["seconds"] / it["seconds"]
        data["files"][path.name] = {"origin": origin, "iterator": it, "import": imp, "ratio": ratio}
        if imp["objects"] >= LARGE_MIN_ELEMENTS:
            merged = _run_worker("import_merged", path)
            data["files"][path.name]["import_merged"] = merged
            merged_rows.append(
                f"| {path.name} | {merged['objects']} | {it['seconds']:.2f} | "
                f"{merged['seconds']:.2f} | {merged['seconds'] / it['seconds']:.2f} | "
                f"{merged['peak_mb']:.0f} |"
            )
        rows.append(
            f"| {path.name} | {imp['products_with_body']} | {imp['objects']} | {imp['meshes']} | "
            f"{imp['failures']} | {it['seconds']:.2f} | {imp['seconds']:.2f} | {ratio:.2f} | "
            f"{it['peak_mb']:.0f} | {imp['peak_mb']:.0f} |"
        )
    map_rows = []
    for path, _ in files:
        if path.name not in ("duplex.ifc", "AC20-FZK-Haus.ifc") and path.parent == SHARED_IFC:
            continue
        m = _run_worker("map", path)
        data["files"][path.name]["map"] = m
        map_rows.append(
            f"| {path.name} | {m['points']} | {m['seconds']:.2f} | {m['points_per_s']:,.0f} | "
            f"{m['points_per_s_no_hidden_removal']:,.0f} |"
        )
    md = (
        "Import = `ImportSession.run()` into a new scene (open, repair, triangulate, build meshes/objects, "
        "link), bpy already imported. Iterator = ifcopenshell.geom.iterator alone over the same products "
        "with the same settings and threads (local coordinates, welded vertices), including opening the "
        "file; the in-memory repair (House.ifc) and the product list are done but not counted. Peak = "
        "ru_maxrss above the process's level before the work (MB). Goal: import <= 1.5x the iterator.\n\n"
        "| file | body products | objects | meshes | failed | iterator s | import s | ratio | "
        "iterator peak MB | import peak MB |\n|---|---|---|---|---|---|---|---|---|---|\n"
        + "\n".join(rows)
        + "\n\nMap sampling (`build_map`, default 100 points/m², model already loaded, storey by storey, "
        "hidden-face removal by raycasting):\n\n| file | points | seconds | points/s | "
        "points/s without hidden-face removal |\n|---|---|---|---|---|\n"
        + "\n".join(map_rows)
        + "\n\nLarge models with merge per storey (one object per storey, `ifc_element` face attribute):"
        "\n\n| file | objects | iterator s | import s | ratio | import peak MB |\n|---|---|---|---|---|---|\n"
        + "\n".join(merged_rows)
        + f"\n\nLarge model: {files[-1][1]}."
    )
    write_section("ifc", "IFC import and BIM map sampling", md, data)


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--worker":
        print(json.dumps(worker(sys.argv[2], sys.argv[3])))
    else:
        main()
