"""Batch projects on Dask: 1, 2 and 4 workers against a serial run, and the scheduling overhead per task.

``python -m bench batch``. Projects (``BIMLOC_BENCH_BATCH_KIND``):
- ``corridor``: synth corridor --small, fast keyframes, refine, two evaluates (about a minute each idle);
- ``light`` (default): bim-map of duplex.ifc, two evaluates of the KITTI 00 ORB run, camera-info — real
  files from ../shared/data, a few seconds each, so the whole bench fits a shared machine.
Eight projects by default (``BIMLOC_BENCH_BATCH_PROJECTS``). Every configuration starts from empty out
folders; cluster start-up is timed apart from the run. The dry run is 100 one-step projects
(camera-info from FOVs) on 2 workers against the same projects run serially in this process.
"""

from __future__ import annotations

import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

from bench.common import ROOT, write_section

DATA = ROOT.parent / "shared" / "data"

LIGHT = """
[project]
name = "{name}"
out = "out"
report = false

[[step]]
run = "bim-map"
ifc = "{data}/ifc/duplex.ifc"
seed = {seed}
out = "map/MAP.ply"

[[step]]
run = "evaluate"
ref = "{data}/trajectories/KITTI_00_gt.txt"
est = "{data}/trajectories/KITTI_00_ORB.txt"
format = "kitti"
align = "{{sequence.align}}"
out = "RESULT.json"

[[step]]
run = "camera-info"
width = 640
height = 480
hfov-deg = 60
out = "K.json"

[[sequence]]
name = "se3"
align = "se3"

[[sequence]]
name = "none"
align = "none"
"""

CORRIDOR = """
[project]
name = "{name}"
out = "out"
report = false

[[step]]
run = "synth"
preset = "corridor"
small = true
seed = {seed}
out = "scene"

[[step]]
run = "evaluate"
ref = "{{out}}/scene/poses_gt.txt"
est = "{{out}}/scene/poses_rough.txt"
out = "rough/RESULT.json"

[[step]]
run = "refine"
model = "{{out}}/scene/model.ifc"
frames = "{{out}}/scene"
poses = "{{out}}/scene/poses_rough.txt"
intrinsics = "{{out}}/scene/intrinsics.json"
out = "refined/REFINED.txt"
report = "refined/REPORT.json"

[[step]]
run = "evaluate"
ref = "{{out}}/scene/poses_gt.txt"
est = "{{out}}/refined/REFINED.txt"
out = "refined/RESULT.json"
"""

TINY = """
[project]
name = "{name}"
out = "out"
report = false

[[step]]
run = "camera-info"
width = 640
height = 480
hfov-deg = {hfov}
out = "K.json"
"""


def _projects(root: Path, template: str, n: int) -> list[Path]:
    paths = []
    for i in range(n):
        folder = root / f"p{i:03d}"
        folder.mkdir(parents=True)
        path = folder / "project.toml"
        path.write_text(template.format(name=f"p{i:03d}", seed=i, data=DATA, hfov=40 + (i % 50)))
        paths.append(path)
    return paths


def _serial(paths) -> tuple[float, float, int]:
    from bimloc_addon.project import run_project

    t0, c0 = time.perf_counter(), time.process_time()
    steps = sum(len(run_project(p, echo=lambda _t: None)["steps"]) for p in paths)
    return time.perf_counter() - t0, time.process_time() - c0, steps


def _on_workers(paths, workers: int) -> dict:
    from dask.distributed import Client, LocalCluster

    from bimloc_addon.project_batch import run_batch

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    startup = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        summaries = run_batch(paths, client=client, echo=lambda _t: None)
        wall = time.perf_counter() - t0
        rss = client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
        worker_cpu = client.run(lambda: time.process_time())
    finally:
        client.close()
        cluster.close()
    assert all(s["status"] == "done" for s in summaries), [s.get("status") for s in summaries]
    return {"workers": workers, "startup_s": startup, "wall_s": wall,
            "tasks": sum(len(s["steps"]) for s in summaries),
            "peak_rss_mb_per_worker": max(rss.values()), "worker_cpu_s": sum(worker_cpu.values())}


def main() -> None:
    kind = os.environ.get("BIMLOC_BENCH_BATCH_KIND", "light")
    n = int(os.environ.get("BIMLOC_BENCH_BATCH_PROJECTS", "8"))
    template = {"light": LIGHT, "corridor": CORRIDOR}[kind]
    load = os.getloadavg()
    root = Path(tempfile.mkdtemp(prefix="bench-batch-"))
    try:
        serial_wall, serial_cpu, tasks = _serial(_projects(root / "serial", template, n))
        runs = [_on_workers(_projects(root / f"w{w}", template, n), w) for w in (1, 2, 4)]
        tiny_serial, _, tiny_tasks = _serial(_projects(root / "tiny-serial", TINY, 100))
        tiny = _on_workers(_projects(root / "tiny", TINY, 100), 2)
    finally:
        shutil.rmtree(root, ignore_errors=True)
    load_after = os.getloadavg()
    rows = [f"| serial (this process) | {serial_wall:.1f} | 1.00 | – | – | {serial_cpu:.1f} |"]
    for r in runs:
        overhead = f"{1000 * (r['wall_s'] - serial_wall) / r['tasks']:.0f}" if r["workers"] == 1 else "–"
        rows.append(f"| {r['workers']} worker(s) | {r['wall_s']:.1f} (+{r['startup_s']:.1f} start) | "
                    f"{serial_wall / r['wall_s']:.2f} | {overhead} | {r['peak_rss_mb_per_worker']:.0f} | "
                    f"{r['worker_cpu_s']:.1f} |")
    per_task_ms = 1000 * (tiny["wall_s"] - tiny_serial / 2) / tiny_tasks
    per_day = serial_wall / n * 1000 / 3600
    markdown = f"""
{n} `{kind}` projects ({tasks} tasks), load average {load[0]:.1f} before and {load_after[0]:.1f} after
(other work shared the 2 cores: read the speed-ups as lower bounds).

| run | wall s | speed-up | overhead per task ms (1 worker vs serial) | peak RSS per worker MB | CPU s |
|---|---|---|---|---|---|
{chr(10).join(rows)}

Dry run: 100 one-step projects (camera-info) on 2 workers: {tiny['wall_s']:.2f} s against {tiny_serial:.2f} s
serially here, i.e. **{per_task_ms:.1f} ms scheduling overhead per task** beyond an ideal 2-way split of the
serial time (cluster start {tiny['startup_s']:.1f} s apart).

On paper: one `{kind}` project takes {serial_wall / n:.1f} s serially here, so a 1,000-sequence day is
{per_day:.1f} core-hours: {per_day / 8:.1f} h on 8 workers, {per_day / 32:.1f} h on 32, if the per-task
overhead above and the bundled steps' start-up stay as measured.
"""
    write_section("batch", "Batch projects on Dask (1, 2, 4 workers)", markdown,
                  {"kind": kind, "projects": n, "serial_wall_s": serial_wall, "serial_cpu_s": serial_cpu,
                   "runs": runs, "tiny": {**tiny, "serial_wall_s": tiny_serial, "per_task_ms": per_task_ms},
                   "load": [load, load_after]})
    print(markdown)


if __name__ == "__main__":
    main()
