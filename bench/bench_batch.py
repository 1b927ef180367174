"""Batch projects on Dask: 1, 2 and 4 workers against a serial run, and the scheduling overhead per task.

``python -m bench batch``. Projects (``BIMLOC_BENCH_BATCH_KIND``):
- ``corridor``: synth corridor --small, fast keyframes, refine, two evaluates (about a minute each idle);
- ``light`` (default): bim-map of duplex.ifc, two evaluates of the KITTI 00 ORB run, camera-info — real
  files from ../shared/data, a few seconds each, so the whole bench fits a shared machine.
Eight projects by default (``BIMLOC_BENCH_BATCH_PROJECTS``). Every configuration starts from empty out
folders; cluster start-up is timed apart from the run. The dry run is 100 one-step projects
(camera-info from FOVs) on 2 workers against the same projects run serially in this process. The refine
part: one refine step over the synthetic corridor (--small, rendered with bpy here) serially, as one task
and as ``--refine-chunk 4`` tasks on 2 workers (``BIMLOC_BENCH_BATCH_REFINE=0`` leaves it out).
CPU figures are this process (driver, its Dask client and, for a LocalCluster, the scheduler) plus the
workers' CPU during the run, start-up excluded.
"""

from __future__ import annotations

import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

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


REFINE = """
[project]
name = "{name}"
out = "out"
report = false

[[step]]
run = "refine"
model = "{scene}/model.ifc"
frames = "{scene}"
poses = "{scene}/poses_rough.txt"
intrinsics = "{scene}/intrinsics.json"
out = "refined/REFINED.txt"
report = "refined/REPORT.json"
colmap = "refined/colmap"
"""


def _projects(root: Path, template: str, n: int, **fields) -> list[Path]:
    paths = []
    for i in range(n):
        folder = root / f"p{i:03d}"
        folder.mkdir(parents=True)
        path = folder / "project.toml"
        path.write_text(template.format(name=f"p{i:03d}", seed=i, data=DATA, hfov=40 + (i % 50), **fields))
        paths.append(path)
    return paths


def _serial(paths) -> tuple[float, float, int]:
    from bimloc_addon.blender_bridge import blender_tools
    from bimloc_addon.project import run_project

    blender = blender_tools()
    t0, c0 = time.perf_counter(), time.process_time()
    steps = sum(len(run_project(p, echo=lambda _t: None, blender=blender)["steps"]) for p in paths)
    return time.perf_counter() - t0, time.process_time() - c0, steps


def _warm() -> None:
    import bimloc_addon.bim.model  # noqa: F401
    import bimloc_addon.vp.refine_run  # noqa: F401


def _on_workers(paths, workers: int, refine_chunk: int | None = None, warm: bool = False) -> dict:
    """``warm``: the workers import the refine code before the clock starts (counted as start-up), as
    workers do after their first task of a long batch."""
    from bimloc_addon.project_batch import connect, run_batch

    t0 = time.perf_counter()
    client, cluster = connect(workers, None)  # the LocalCluster that run --workers starts
    if warm:
        client.run(_warm)
    startup = time.perf_counter() - t0
    try:
        before = client.run(time.process_time)
        t0, c0 = time.perf_counter(), time.process_time()
        summaries = run_batch(paths, client=client, echo=lambda _t: None, refine_chunk=refine_chunk)
        wall, driver_cpu = time.perf_counter() - t0, time.process_time() - c0
        rss = client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
        after = client.run(time.process_time)
    finally:
        client.close()
        cluster.close()
    assert all(s["status"] == "done" for s in summaries), [s.get("status") for s in summaries]
    worker_cpu = sum(after[w] - before[w] for w in after)
    return {"workers": workers, "startup_s": startup, "wall_s": wall,
            "tasks": sum(len(s["steps"]) for s in summaries), "driver_cpu_s": driver_cpu,
            "peak_rss_mb_per_worker": max(rss.values()), "worker_cpu_s": worker_cpu,
            "cpu_s": driver_cpu + worker_cpu, "summaries": summaries}


def _repeated(scene: Path, folder: Path, copies: int) -> Path:
    """The scene's keyframe sequence ``copies`` times over (the same images, timestamps and rough poses
    100 s apart per copy): a longer sequence of real keyframes against the same model."""
    from bimloc_addon.formats.trajectory import Trajectory, read_tum, write_tum
    from bimloc_addon.vp.refine_run import list_frames

    folder.mkdir(parents=True)
    for name in ("model.ifc", "intrinsics.json"):
        (folder / name).symlink_to(scene / name)
    frames, rough = list_frames(scene), read_tum(scene / "poses_rough.txt")
    (folder / "rgb.txt").write_text("".join(f"{t + 100 * k:.6f} {path}\n" for k in range(copies)
                                            for t, path in frames))
    write_tum(folder / "poses_rough.txt", Trajectory(
        np.concatenate([rough.timestamps + 100 * k for k in range(copies)]),
        np.concatenate([rough.poses] * copies)))
    return folder


def _refine_part(root: Path, copies: int = 4, chunk: int = 15) -> dict:
    """One refine step over the synthetic corridor's keyframes ``copies`` times over: serially here, as
    one task and as chunks of ``chunk`` keyframes on 2 workers that imported the refine code already."""
    from bimloc_addon.blender_bridge import blender_tools
    from bimloc_addon.synth.presets import generate

    generate("corridor", root / "scene", seed=0, small=True, render_views=blender_tools().render_views)
    scene = _repeated(root / "scene", root / "long", copies)
    serial_wall, serial_cpu, _ = _serial(_projects(root / "serial", REFINE, 1, scene=scene))
    one = _on_workers(_projects(root / "one", REFINE, 1, scene=scene), 2, warm=True)
    chunked = _on_workers(_projects(root / "chunked", REFINE, 1, scene=scene), 2, chunk, warm=True)
    (entry,) = chunked["summaries"][0]["steps"]
    return {"keyframes": sum(1 for line in (scene / "rgb.txt").read_text().splitlines() if line.strip()),
            "copies": copies, "refine_chunk": chunk, "serial_wall_s": serial_wall, "serial_cpu_s": serial_cpu,
            "one_task": one, "chunked": chunked, "chunks": len(entry["chunks"])}


def main() -> None:
    kind = os.environ.get("BIMLOC_BENCH_BATCH_KIND", "light")
    n = int(os.environ.get("BIMLOC_BENCH_BATCH_PROJECTS", "8"))
    template = {"light": LIGHT, "corridor": CORRIDOR}[kind]
    load = os.getloadavg()
    root = Path(tempfile.mkdtemp(prefix="bench-batch-"))
    try:
        serial_wall, serial_cpu, tasks = _serial(_projects(root / "serial", template, n))
        runs = [_on_workers(_projects(root / f"w{w}", template, n), w) for w in (1, 2, 4)]
        load_dry = os.getloadavg()
        tiny_serial, tiny_serial_cpu, tiny_tasks = _serial(_projects(root / "tiny-serial", TINY, 100))
        tiny = _on_workers(_projects(root / "tiny", TINY, 100), 2)
        load_dry_after = os.getloadavg()
        with_refine = os.environ.get("BIMLOC_BENCH_BATCH_REFINE", "1") != "0"
        refine = _refine_part(root / "refine") if with_refine else None
    finally:
        shutil.rmtree(root, ignore_errors=True)
    load_after = os.getloadavg()
    for r in [*runs, tiny, *((refine["one_task"], refine["chunked"]) if refine else ())]:
        del r["summaries"]
    rows = [f"| serial (this process) | {serial_wall:.1f} | 1.00 | – | – | {serial_cpu:.1f} |"]
    for r in runs:
        overhead = f"{1000 * (r['wall_s'] - serial_wall) / r['tasks']:.0f}" if r["workers"] == 1 else "–"
        rows.append(f"| {r['workers']} worker(s) | {r['wall_s']:.1f} (+{r['startup_s']:.1f} start) | "
                    f"{serial_wall / r['wall_s']:.2f} | {overhead} | {r['peak_rss_mb_per_worker']:.0f} | "
                    f"{r['cpu_s']:.1f} |")
    per_task_ms = 1000 * (tiny["wall_s"] - tiny_serial / 2) / tiny_tasks
    per_task_cpu_ms = 1000 * (tiny["cpu_s"] - tiny_serial_cpu) / tiny_tasks
    refine_md = ""
    if refine:
        one, chunked = refine["one_task"], refine["chunked"]
        refine_md = f"""
Refine chunks: one refine step over {refine['keyframes']} keyframes (the synthetic corridor's, --small,
{refine['copies']} times over with shifted timestamps): serially here {refine['serial_wall_s']:.1f} s wall
/ {refine['serial_cpu_s']:.1f} s CPU; on 2 workers (refine code imported first) as one task
{one['wall_s']:.1f} s / {one['cpu_s']:.1f} s CPU; as `--refine-chunk {refine['refine_chunk']}`
({refine['chunks']} chunks and a merge) {chunked['wall_s']:.1f} s / {chunked['cpu_s']:.1f} s CPU,
**speed-up {one['wall_s'] / chunked['wall_s']:.2f}** over one task (each worker loads the model once,
`keep_last_refiner`, then refines its chunks' keyframes).
"""
    per_day = serial_wall / n * 1000 / 3600
    markdown = f"""
{n} `{kind}` projects ({tasks} tasks), 1-min load average {load[0]:.1f} before and {load_after[0]:.1f}
after (the run's own workers count in it). The serial run already keeps
{serial_cpu / serial_wall:.1f} cores busy (render, raycast and OpenCV threads), so on this 2-core machine
{2 * serial_wall / serial_cpu:.2f}x is the most any number of workers can gain over it.

| run | wall s | speed-up | overhead per task ms (1 worker vs serial) | peak RSS per worker MB | CPU s |
|---|---|---|---|---|---|
{chr(10).join(rows)}

Dry run: 100 one-step projects (camera-info) on 2 workers: {tiny['wall_s']:.2f} s against {tiny_serial:.2f} s
serially here, i.e. **{per_task_ms:.1f} ms scheduling overhead per task** beyond an ideal 2-way split of the
serial time (cluster start {tiny['startup_s']:.1f} s apart; load average {load_dry[0]:.1f} before,
{load_dry_after[0]:.1f} after). In CPU, which other work does not inflate: {tiny['cpu_s']:.2f} s (driver,
client and scheduler {tiny['driver_cpu_s']:.2f} s, workers {tiny['worker_cpu_s']:.2f} s) against
{tiny_serial_cpu:.2f} s serially, **{per_task_cpu_ms:.1f} ms CPU per task**.
{refine_md}
On paper: one `{kind}` project takes {serial_wall / n:.1f} s serially here, so a 1,000-sequence day is
{per_day:.1f} core-hours: {per_day / 8:.1f} h on 8 workers, {per_day / 32:.1f} h on 32, if the per-task
overhead above and the bundled steps' start-up stay as measured.
"""
    write_section("batch", "Batch projects on Dask (1, 2, 4 workers)", markdown,
                  {"kind": kind, "projects": n, "serial_wall_s": serial_wall, "serial_cpu_s": serial_cpu,
                   "runs": runs,
                   "tiny": {**tiny, "serial_wall_s": tiny_serial, "serial_cpu_s": tiny_serial_cpu,
                            "per_task_ms": per_task_ms, "per_task_cpu_ms": per_task_cpu_ms,
                            "load": [load_dry, load_dry_after]},
                   "refine": refine, "load": [load, load_after]})
    print(markdown)


if __name__ == "__main__":
    main()
