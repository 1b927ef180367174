"""Batch projects on Dask: step order from paths, sequences, serial-identical outputs, failures that leave
the rest going, worker loss, and resuming a run."""

import contextlib
import filecmp
import json
import math
import os
import shutil
import signal
import textwrap
import threading
import time
from pathlib import Path

import pytest

from bench.bench_batch import REFINE, _projects, _repeated
from bimloc_addon.cli import main
from bimloc_addon.errors import InputError
from bimloc_addon.project import load_project, run_project
from bimloc_addon.project_batch import run_batch, step_dependencies

DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
TRAJ = DATA / "trajectories"
IFC = DATA / "ifc"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data (real test files) not present")

PROJECT = """
[project]
name = "{name}"
out = "out-{name}"
report = {report}

[[step]]
run = "camera-info"
width = 640
height = 480
hfov-deg = 60
out = "K.json"

[[step]]
run = "evaluate"
ref = "{traj}/freiburg1_xyz-groundtruth.txt"
est = "{{sequence.est}}"
align = "se3"
out = "RESULT.json"

[[step]]
run = "camera-info"
file = "{{out}}/K.json"
out = "K2.json"

[[step]]
run = "bim-map"
ifc = "{ifc}/SmallModelIfc2x3.ifc"
density = 20
out = "map/MAP.ply"

[[sequence]]
name = "rgbd"
est = "{traj}/freiburg1_xyz-rgbdslam.txt"

[[sequence]]
name = "drift"
est = "{traj}/freiburg1_xyz-rgbdslam_drift.txt"
"""


def _project(folder: Path, name: str, report: str = "false", text: str = PROJECT) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.toml"
    path.write_text(textwrap.dedent(text).format(name=name, report=report, traj=TRAJ, ifc=IFC))
    return path


@pytest.fixture(scope="module")
def client():
    distributed = pytest.importorskip("dask.distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


@needs_data
def test_sequences_and_dependencies(tmp_path):
    project = load_project(_project(tmp_path, "p"))
    labels = [s.label for s in project.steps]
    assert labels == ["01-camera-info", "02-evaluate@rgbd", "02-evaluate@drift", "03-camera-info",
                      "04-bim-map"]
    # Only the second camera-info reads an earlier output; the rest are independent.
    assert step_dependencies(project) == {0: set(), 1: set(), 2: set(), 3: {0}, 4: set()}


def test_sequence_errors_name_the_field(tmp_path):
    text = "[[step]]\nrun = 'camera-info'\nfile = '{{sequence.k}}'\nout = 'K.json'\n"
    with pytest.raises(InputError, match=r"names \{sequence.…\} .* but no \[\[sequence\]\]"):
        load_project(_project(tmp_path, "a", text=text))
    with pytest.raises(InputError, match=r"sequence 'x' has no field 'k'; it has j, name"):
        load_project(_project(tmp_path, "b", text=text + "[[sequence]]\nname = 'x'\nj = 'K.json'\n"))
    with pytest.raises(InputError, match=r"sequence\[2\]\.name = 'x': two sequences have this name"):
        load_project(_project(tmp_path, "c", text=text + "[[sequence]]\nname = 'x'\nk = 'a'\n" * 2))


def _compare_trees(serial: Path, batch: Path) -> int:
    """Every output file byte for byte, but logs, PROJECT.json and the report (times differ)."""
    files = [p.relative_to(serial) for p in serial.rglob("*")
             if p.is_file() and p.name != "PROJECT.json" and p.relative_to(serial).parts[0] not in ("logs",)]
    assert sorted(files) == sorted(p.relative_to(batch) for p in batch.rglob("*")
                                   if p.is_file() and p.name != "PROJECT.json"
                                   and p.relative_to(batch).parts[0] not in ("logs",))
    for rel in files:
        assert filecmp.cmp(serial / rel, batch / rel, shallow=False), rel
    return len(files)


@needs_data
@pytest.mark.slow
def test_batch_outputs_match_a_serial_run_and_rerun_skips(tmp_path, client, capsys):
    serial = [_project(tmp_path / "serial", n) for n in ("p1", "p2")]
    for path in serial:
        run_project(path)
    batch = [_project(tmp_path / "batch", n) for n in ("p1", "p2")]
    summaries = run_batch(batch, client=client)
    assert [s["status"] for s in summaries] == ["done", "done"]
    for s_path, b_path in zip(serial, batch, strict=True):
        name = s_path.stem
        assert _compare_trees(s_path.parent / f"out-{name}", b_path.parent / f"out-{name}") == 7
        state = json.loads((b_path.parent / f"out-{name}" / "PROJECT.json").read_text())
        assert [e["label"] for e in state["steps"]] == [e["label"] for e in
                                                        json.loads((s_path.parent / f"out-{name}" /
                                                                    "PROJECT.json").read_text())["steps"]]
        assert {e["status"] for e in state["steps"]} == {"ran"}
    ate = json.loads((tmp_path / "batch" / "out-p1" / "rgbd" / "RESULT.json").read_text())["ate_trans_m"]
    assert ate["rmse"] == pytest.approx(0.013470, abs=1e-6)  # evo's figure (shared/data/README.md)
    out = capsys.readouterr().out
    assert "batch p1: 5/5 done (0 up to date), 0 running, 0 failed" in out
    # A second run skips everything; a deleted output re-runs only its step.
    (tmp_path / "batch" / "out-p2" / "drift" / "RESULT.json").unlink()
    again = run_batch(batch, client=client)
    assert [e["status"] for e in again[0]["steps"]] == ["skipped"] * 5
    assert [e["status"] for e in again[1]["steps"]] == ["skipped", "skipped", "ran", "skipped", "skipped"]


@needs_data
@pytest.mark.slow
def test_failed_step_blocks_its_dependents_only_and_resumes(tmp_path, client):
    text = PROJECT.replace('file = "{{out}}/K.json"', 'file = "{{project}}/given.json"')
    text += '\n[[step]]\nrun = "camera-info"\nfile = "{{out}}/K2.json"\nout = "K3.json"\n'
    path = _project(tmp_path, "f", text=text)
    (summary,) = run_batch([path], client=client)
    status = {e["label"]: e["status"] for e in summary["steps"]}
    assert summary["status"] == "failed"
    assert status == {"01-camera-info": "ran", "02-evaluate@rgbd": "ran", "02-evaluate@drift": "ran",
                      "03-camera-info": "failed", "04-bim-map": "ran", "05-camera-info": "blocked"}
    failed = next(e for e in summary["steps"] if e["status"] == "failed")
    assert "given.json" in failed["error"]
    blocked = next(e for e in summary["steps"] if e["status"] == "blocked")
    assert "03-camera-info" in blocked["error"]
    # PROJECT.json holds every finished task: a new run skips them and runs only what is left.
    shutil.copy(tmp_path / "out-f" / "K.json", tmp_path / "given.json")
    (summary,) = run_batch([path], client=client)
    status = {e["label"]: e["status"] for e in summary["steps"]}
    assert summary["status"] == "done"
    assert status == {"01-camera-info": "skipped", "02-evaluate@rgbd": "skipped",
                      "02-evaluate@drift": "skipped", "03-camera-info": "ran", "04-bim-map": "skipped",
                      "05-camera-info": "ran"}


@needs_data
def test_cli_needs_workers_for_several_projects_and_dask_for_workers(tmp_path, capsys):
    a, b = _project(tmp_path, "a"), _project(tmp_path, "b")
    assert main(["run", str(a), str(b)]) == 1
    assert "several projects run on Dask workers: add --workers N" in capsys.readouterr().err
    assert main(["run", str(a), "--workers", "0"]) == 1
    assert "--workers 0: expected 1 or more" in capsys.readouterr().err
    assert main(["run", str(a), "--refine-chunk", "4"]) == 1
    assert "--refine-chunk splits refine steps across Dask workers" in capsys.readouterr().err
    assert main(["run", str(a), "--workers", "1", "--refine-chunk", "0"]) == 1
    assert "--refine-chunk 0: expected 1 or more keyframes" in capsys.readouterr().err


@needs_data
@pytest.mark.slow
def test_cli_runs_projects_on_a_local_cluster_and_writes_the_batch_page(tmp_path, capsys):
    paths = [_project(tmp_path, n, report="true") for n in ("a", "b")]
    (tmp_path / "b.toml").write_text((tmp_path / "b.toml").read_text().replace("/freiburg1_xyz-rgbdslam.txt",
                                                                               "/missing.txt"))
    rc = main(["run", *map(str, paths), "--workers", "2", "--batch-out", str(tmp_path / "batch")])
    out = capsys.readouterr().out
    assert rc == 1 and "1 of 2 project(s) failed: b" in out
    assert "batch: 2 project(s) on 2 worker(s)" in out
    records = {r["name"]: r for r in json.loads((tmp_path / "batch" / "BATCH.json").read_text())["projects"]}
    assert records["a"]["status"] == "done" and records["b"]["status"] == "failed"
    assert records["a"]["figures"]["rgbd ate_trans_m"] == pytest.approx(0.013470, abs=1e-6)
    assert Path(records["a"]["report"]).is_file() and records["b"]["report"] is None
    assert any("02-evaluate@rgbd" in e and "missing.txt" in e for e in records["b"]["errors"])
    page = (tmp_path / "batch" / "batch.html").read_text()
    assert "href='../out-a/report/report.html'" in page and "missing.txt" in page


SLOW_STEP = """
[project]
name = "k"
out = "out-k"
report = false

[[step]]
run = "bim-map"
ifc = "{ifc}/duplex.ifc"
density = 100
out = "map/MAP.ply"

[[step]]
run = "camera-info"
width = 640
height = 480
hfov-deg = 60
out = "K.json"
"""


@needs_data
@pytest.mark.slow
def test_a_killed_worker_has_its_task_rerun_elsewhere(tmp_path, client):
    path = _project(tmp_path, "k", text=SLOW_STEP)
    pids = client.run(os.getpid)
    result = {}
    runner = threading.Thread(target=lambda: result.update(s=run_batch([path], client=client)))
    runner.start()
    victim = None
    deadline = time.monotonic() + 60
    while victim is None and time.monotonic() < deadline:
        for address, keys in client.processing().items():
            if any("bim-map" in str(k) for k in keys):
                victim = address
        time.sleep(0.05)
    assert victim is not None, "the bim-map task never started"
    time.sleep(0.5)  # it is importing/triangulating now
    os.kill(pids[victim], signal.SIGKILL)
    runner.join(timeout=180)
    assert not runner.is_alive()
    (summary,) = result["s"]
    assert summary["status"] == "done"
    assert [e["status"] for e in summary["steps"]] == ["ran", "ran"]
    assert (tmp_path / "out-k" / "map" / "MAP.ply").stat().st_size > 1_000_000
    assert pids[victim] not in client.run(os.getpid).values()


@needs_data
@pytest.mark.slow
def test_background_batch_reports_progress_until_done(tmp_path, client):
    from bimloc_addon.project_batch import BackgroundBatch

    path = _project(tmp_path, "bg")
    batch = BackgroundBatch([path], scheduler=client.scheduler.address)
    lines = set()
    deadline = time.monotonic() + 120
    while not batch.finished and time.monotonic() < deadline:
        lines.add(batch.line)
        time.sleep(0.02)
    assert batch.finished and batch.error is None
    assert (batch.done, batch.total) == (5, 5)
    assert batch.summaries[0]["status"] == "done"
    assert any(line.startswith("batch bg: ") for line in lines)


@needs_data
@pytest.mark.slow
@pytest.mark.blender
def test_sidebar_run_project_sends_it_to_the_scheduler_in_the_preferences(bpy_scene, addon, tmp_path,
                                                                            client):
    import bpy

    path = _project(tmp_path, "ui")
    prefs = addon.panels.preferences.preferences(bpy.context)
    bpy_scene.bimloc.project_path = str(path)
    prefs.scheduler_address = client.scheduler.address
    try:
        assert bpy.ops.bimloc.run_project() == {"FINISHED"}
        state = addon.panels.state.get_step_state(bpy_scene, "capture")
        assert state[0] == "done"
        steps = json.loads((tmp_path / "out-ui" / "PROJECT.json").read_text())["steps"]
        assert [s["status"] for s in steps] == ["ran"] * 5
        prefs.scheduler_address = "tcp://127.0.0.1:9"  # nothing listens: the error names the address
        with pytest.raises(RuntimeError, match=r"tcp://127.0.0.1:9: no Dask scheduler answered"):
            bpy.ops.bimloc.run_project(force=True)
    finally:
        prefs.scheduler_address = ""
        bpy_scene.bimloc.project_path = ""
        for step in addon.panels.state.STEP_IDS:
            addon.panels.state.set_step_state(bpy_scene, step, "not_run", {})


@pytest.mark.slow
@pytest.mark.blender
def test_sidebar_run_project_splits_refine_into_the_chunks_the_preferences_ask_for(
        bpy_scene, addon, tmp_path, client, synth_corridor_small):
    import bpy

    (path,) = _projects(tmp_path, REFINE, 1, scene=synth_corridor_small)
    prefs = addon.panels.preferences.preferences(bpy.context)
    bpy_scene.bimloc.project_path = str(path)
    prefs.scheduler_address, prefs.refine_chunk = client.scheduler.address, 6
    try:
        assert bpy.ops.bimloc.run_project() == {"FINISHED"}
    finally:
        prefs.scheduler_address, prefs.refine_chunk = "", 0
        bpy_scene.bimloc.project_path = ""
        for step in addon.panels.state.STEP_IDS:
            addon.panels.state.set_step_state(bpy_scene, step, "not_run", {})
    (entry,) = json.loads((path.parent / "out" / "PROJECT.json").read_text())["steps"]
    assert entry["status"] == "ran"
    assert [c["keyframes"] for c in entry["chunks"]] == ["0:6", "6:12", "12:15"]
    assert len((path.parent / "out" / "refined" / "REFINED.txt").read_text().splitlines()) >= 15


def test_sequence_fields_are_checked_as_the_option_wants_them(tmp_path):
    text = ("[[step]]\nrun = 'camera-info'\nwidth = 640\nheight = 480\nhfov-deg = '{{sequence.hfov}}'\n"
            "out = 'K.json'\n[[sequence]]\nname = 'wide'\nhfov = 90\n"
            "[[sequence]]\nname = 'odd'\nhfov = 'x'\n")
    with pytest.raises(InputError, match=r"step\[1\]\.hfov_deg \(odd\) = 'x': expected a number"):
        load_project(_project(tmp_path, "a", text=text))
    project = load_project(_project(tmp_path, "b", text=text.replace("'x'", "60.5")))
    assert [s.options["hfov_deg"] for s in project.steps] == [90, 60.5]
    (summary,) = [run_project(project.path)]
    assert [e["label"] for e in summary["steps"]] == ["01-camera-info@wide", "01-camera-info@odd"]
    k = json.loads((tmp_path / "out" / "b" / "odd" / "K.json").read_text())
    assert k["fx"] == pytest.approx(320 / math.tan(math.radians(60.5 / 2)), rel=1e-9)


@needs_data
@pytest.mark.slow
def test_a_run_killed_midway_skips_its_finished_tasks_when_started_again(tmp_path):
    import subprocess
    import sys

    text = SLOW_STEP.replace('name = "k"', 'name = "r"').replace("out-k", "out-r")
    path = _project(tmp_path, "r", text=text)
    state = tmp_path / "out-r" / "PROJECT.json"
    cmd = [sys.executable, "-m", "bimloc_addon", "run", str(path), "--workers", "2",
           "--batch-out", str(tmp_path / "batch")]
    root = Path(__file__).resolve().parent.parent
    proc = subprocess.Popen(cmd, cwd=root, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # camera-info is recorded while bim-map still runs
            if state.is_file() and '"02-camera-info"' in state.read_text():
                break
            time.sleep(0.05)
        else:
            pytest.fail("camera-info was never recorded")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and its LocalCluster, mid bim-map
        proc.wait()
    recorded = json.loads(state.read_text())["steps"]
    assert [(e["label"], e["status"]) for e in recorded] == [("02-camera-info", "ran")]
    again = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-2000:]
    statuses = {e["label"]: e["status"] for e in json.loads(state.read_text())["steps"]}
    assert statuses == {"01-bim-map": "ran", "02-camera-info": "skipped"}


def _without_timings(report: dict) -> dict:
    """REPORT.json less what differs between any two runs: the per-keyframe and median milliseconds."""
    for frame in report["frames"]:
        del frame["ms"], frame["cpu_ms"]
    del report["summary"]["median_ms_per_keyframe"]
    return report


@pytest.mark.slow
@pytest.mark.blender  # the synthetic corridor's keyframes are rendered with bpy
def test_refine_chunks_merge_into_the_serial_outputs_and_a_rerun_skips_finished_chunks(
        tmp_path, client, synth_corridor_small):
    (serial_project,) = _projects(tmp_path / "serial", REFINE, 1, scene=synth_corridor_small)
    run_project(serial_project)
    (path,) = _projects(tmp_path / "chunked", REFINE, 1, scene=synth_corridor_small)
    out = path.parent / "out"
    state = out / "PROJECT.json"
    # Stopped once a chunk is recorded: finished chunks stay in PROJECT.json, the step has no outputs.
    stop, result = threading.Event(), {}
    runner = threading.Thread(target=lambda: result.update(
        s=run_batch([path], client=client, refine_chunk=2, stop=stop, echo=lambda _t: None)))
    runner.start()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not stop.is_set():
        with contextlib.suppress(OSError, ValueError, KeyError, IndexError):
            if any(c["status"] == "ran" for c in json.loads(state.read_text())["steps"][0]["chunks"]):
                stop.set()
        time.sleep(0.05)
    runner.join(timeout=120)
    assert stop.is_set() and not runner.is_alive()
    (summary,) = result["s"]
    assert summary["status"] == "cancelled" and not (out / "refined" / "REFINED.txt").exists()
    chunks = json.loads(state.read_text())["steps"][0]["chunks"]
    assert [c["keyframes"] for c in chunks] == ["0:2", "2:4", "4:6", "6:8", "8:10", "10:12", "12:14", "14:15"]
    finished = {c["keyframes"] for c in chunks if c["status"] == "ran"}
    assert finished and len(finished) < len(chunks)
    # Started again: the finished chunks are skipped, the others run, the merge writes the serial outputs.
    (summary,) = run_batch([path], client=client, refine_chunk=2)
    assert summary["status"] == "done"
    (entry,) = summary["steps"]
    assert entry["status"] == "ran"
    assert {c["keyframes"]: c["status"] for c in entry["chunks"]} == {
        c["keyframes"]: "skipped" if c["keyframes"] in finished else "ran" for c in chunks}
    serial = serial_project.parent / "out"
    for rel in ("refined/REFINED.txt", "refined/colmap/cameras.txt", "refined/colmap/images.txt",
                "refined/colmap/points3D.txt"):
        assert filecmp.cmp(serial / rel, out / rel, shallow=False), rel
    merged = json.loads((out / "refined" / "REPORT.json").read_text())
    expected = json.loads((serial / "refined" / "REPORT.json").read_text())
    assert merged["summary"]["n_keyframes"] == 15
    assert _without_timings(merged) == _without_timings(expected)
    assert not (out / ".chunks").exists()
    assert "refine (direct):" in (out / "logs" / "01-refine.log").read_text()
    # A third run finds the step fresh (chunking is not one of its options: a serial run skips it too).
    assert run_project(path)["steps"][0]["status"] == "skipped"


@pytest.mark.slow
@pytest.mark.blender  # the synthetic corridor's keyframes are rendered with bpy
def test_a_worker_killed_mid_chunk_has_the_chunk_rerun_and_the_merge_is_the_serial_output(
        tmp_path, client, synth_corridor_small):
    scene = _repeated(synth_corridor_small, tmp_path / "long", copies=4)  # 60 keyframes
    (serial_project,) = _projects(tmp_path / "serial", REFINE, 1, scene=scene)
    run_project(serial_project)
    (path,) = _projects(tmp_path / "chunked", REFINE, 1, scene=scene)
    pids = client.run(os.getpid)
    result = {}
    runner = threading.Thread(target=lambda: result.update(
        s=run_batch([path], client=client, refine_chunk=20, echo=lambda _t: None)))
    runner.start()

    def running_chunks() -> dict:
        return {key: address for address, keys in client.processing().items() for key in keys
                if "refine#" in str(key)}

    victim, deadline = None, time.monotonic() + 120
    while victim is None and time.monotonic() < deadline:
        for key, address in running_chunks().items():
            time.sleep(0.3)  # loading the model or refining its keyframes now
            if running_chunks().get(key) == address:
                victim = address
                break
        time.sleep(0.02)
    assert victim is not None, "no chunk ran long enough to be killed midway"
    os.kill(pids[victim], signal.SIGKILL)
    runner.join(timeout=240)
    assert not runner.is_alive()
    (summary,) = result["s"]
    assert summary["status"] == "done"
    (entry,) = summary["steps"]
    assert [(c["keyframes"], c["status"]) for c in entry["chunks"]] == [
        ("0:20", "ran"), ("20:40", "ran"), ("40:60", "ran")]
    serial, out = serial_project.parent / "out", path.parent / "out"
    for rel in ("refined/REFINED.txt", "refined/colmap/images.txt"):
        assert filecmp.cmp(serial / rel, out / rel, shallow=False), rel
    assert pids[victim] not in client.run(os.getpid).values()


@pytest.mark.slow
@pytest.mark.blender
def test_workers_spawned_after_bpy_was_imported_load_the_blender_layer():
    """A worker inherits its parent's sys.path, where Blender's scripts-side bpy package shadows the
    bpy module once the parent has imported it; the Blender layer must still load on the worker."""
    import bpy  # noqa: F401

    distributed = pytest.importorskip("dask.distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as c:
        def load_layer():
            from bimloc_addon import blender_bridge

            return blender_bridge.blender_layer().__name__

        assert c.submit(load_layer).result(timeout=120).startswith("bl_ext.")


def _refine_project_of_blank_frames(tmp_path: Path) -> Path:
    """A refine step over 7 keyframes (empty files) whose intrinsics and model do not exist."""
    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "rgb.txt").write_text("".join(f"{i}.0 {i}.png\n" for i in range(7)))
    for i in range(7):
        (frames / f"{i}.png").touch()
    (path,) = _projects(tmp_path / "p", REFINE.replace('frames = "{scene}"', f'frames = "{frames}"'), 1,
                        scene=tmp_path)
    return path


def test_refine_chunk_ranges_cover_the_keyframes_once(tmp_path):
    from bimloc_addon.project_batch import refine_chunks
    from bimloc_addon.vp.refine_run import keyframe_range

    path = _refine_project_of_blank_frames(tmp_path)
    project = load_project(path)
    (step,) = project.steps
    assert refine_chunks(project, step, 3) == [(0, 3), (3, 6), (6, 7)]
    assert refine_chunks(project, step, 7) == [] and refine_chunks(project, step, None) == []
    step.options["keyframes"] = "0:4"  # a step that picks its keyframes itself runs as one task
    assert refine_chunks(project, step, 3) == []
    assert keyframe_range("3:") == slice(3, None) and keyframe_range(":5") == slice(None, 5)
    for bad in ("3", "a:b", "-1:4"):
        with pytest.raises(InputError, match="--keyframes"):
            keyframe_range(bad)


@pytest.mark.slow
def test_a_failing_chunk_fails_its_step_with_its_keyframes_and_message(tmp_path, client):
    path = _refine_project_of_blank_frames(tmp_path)
    lines = []
    (summary,) = run_batch([path], client=client, refine_chunk=3, echo=lines.append)
    (entry,) = summary["steps"]
    assert summary["status"] == "failed" and entry["status"] == "failed"
    assert [c["status"] for c in entry["chunks"]] == ["failed"] * 3
    assert entry["error"].startswith("keyframes 0:3: step[1] (refine): "), entry["error"]
    assert "intrinsics.json" in entry["error"], entry["error"]
    assert any("01-refine keyframe chunks 0/3 done" in line for line in lines)


@needs_data
@pytest.mark.slow
def test_a_worker_keeps_the_last_refine_model_until_its_file_changes(tmp_path):
    from bimloc_addon.vp import refine_run

    frames = tmp_path / "frames"
    frames.mkdir()
    (frames / "0.0.png").touch()
    (tmp_path / "poses.txt").write_text("0.0 0 0 1.5 0 0 0 1\n")
    (tmp_path / "K.json").write_text('{"width": 64, "height": 48, "fx": 50, "fy": 50, "cx": 31.5, '
                                     '"cy": 23.5}')
    model = tmp_path / "model.ifc"
    shutil.copy(IFC / "SmallModelIfc2x3.ifc", model)

    def refiner():
        return refine_run.prepare(model, frames, tmp_path / "poses.txt", tmp_path / "K.json").refiner

    try:
        assert refiner() is not refiner()  # off by default: every run loads its model
        refine_run.keep_last_refiner()
        first = refiner()
        assert refiner() is first
        os.utime(model, ns=(model.stat().st_atime_ns, model.stat().st_mtime_ns + 10**9))
        assert refiner() is not first
    finally:
        refine_run.keep_last_refiner(False)


@pytest.mark.slow
def test_local_workers_share_the_cores_and_keep_mallocs_defaults(monkeypatch):
    pytest.importorskip("dask.distributed")
    from bimloc_addon.project_batch import connect

    for name in ("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)  # a cluster started earlier in this process sets them
    client, cluster = connect(2, None)
    try:
        env = client.run(lambda: (os.environ.get("MALLOC_TRIM_THRESHOLD_"),
                                  os.environ.get("OMP_NUM_THREADS")))
    finally:
        client.close()
        cluster.close()
    threads = str(max(1, (os.cpu_count() or 1) // 2))
    assert list(env.values()) == [(None, threads)] * 2
