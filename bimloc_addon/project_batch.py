"""Many projects at once on Dask distributed: every project step (per sequence) is a task on a worker.

``run_batch(paths, workers=N)`` starts an embedded ``LocalCluster`` of N worker processes with one
thread each (bpy is not thread-safe; a worker keeps what it loaded, the Blender layer included);
``scheduler="tcp://host:8786"`` sends the same run to an existing cluster, whose workers must be able to
import ``bimloc_addon``. This process, the driver, owns every PROJECT.json: a step is planned when the
earlier steps whose outputs it reads have finished, skipped when it is fresh (the rules of ``run``),
submitted otherwise, and its entry is written to PROJECT.json the moment it finishes — so a run killed
and started again skips every finished step. Workers run a step through its command exactly as a serial
run does, so the outputs are the same files. The scheduler re-runs a task whose worker died on another
worker. A step that fails (an input error) is recorded with its project, step and message, the steps
that read its outputs are ``blocked``, and every other task goes on.

``refine_chunk=K`` splits each refine step into tasks of K keyframes (``refine --keyframes START:STOP``,
their outputs under ``<out>/.chunks/<label>/``) and one merge task that writes the step's REFINED.txt,
REPORT.json (and COLMAP model) exactly as a serial run does; each chunk is recorded in the step's
PROJECT.json entry as it finishes, so a run killed midway re-runs only the chunks that had not finished.
"""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from .errors import BimlocError, InputError
from .fileio import write_json
from .project import (
    Project,
    ProjectRun,
    Step,
    finish_project,
    is_fresh,
    prepare,
    referenced_paths,
    resolved_options,
    step_digest,
)

CHUNK_DIR = ".chunks"  # under a project's out folder: the keyframe chunks of its refine steps, until merged


def _overlaps(a: Path, b: Path) -> bool:
    return a == b or a in b.parents or b in a.parents


def step_dependencies(project: Project) -> dict[int, set[int]]:
    """Step position -> positions of the earlier steps whose outputs it reads (a path equal to, inside or
    above one of their outputs). Steps that share nothing run in parallel."""
    paths = [referenced_paths(project, step) for step in project.steps]
    deps = {}
    for j, (reads, _writes) in enumerate(paths):
        deps[j] = {
            i for i in range(j) for out in paths[i][1] for path in reads if _overlaps(path, out)
        }
    return deps


@dataclass
class _ProjectTasks:
    """One project's run in the batch: its ProjectRun (state, PROJECT.json) and where each step stands;
    ``counts`` of its steps per state and ``overall``, the counts of the whole batch (shared by its
    projects), kept as states change so that a progress line costs the same for 10 or 1,000 projects."""

    run: ProjectRun
    deps: dict[int, set[int]]
    overall: Counter = field(default_factory=Counter)
    state: dict[int, str] = field(default_factory=dict)  # position -> running|ran|skipped|failed|blocked
    counts: Counter = field(default_factory=Counter)

    def mark(self, j: int, status: str) -> None:
        for counter in (self.counts, self.overall):
            if j in self.state:
                counter[self.state[j]] -= 1
            counter[status] += 1
        self.state[j] = status

    @property
    def name(self) -> str:
        return self.run.project.name

    def count(self, *states) -> int:
        return sum(self.counts[s] for s in states)

    @property
    def finished(self) -> bool:
        return len(self.state) == self.run.total and not self.count("running")

    def ready(self) -> list[int]:
        """Steps not started whose dependencies all ran or were skipped."""
        return [
            j for j in range(self.run.total)
            if j not in self.state and all(self.state.get(i) in ("ran", "skipped") for i in self.deps[j])
        ]

    def block_dependents(self) -> list[int]:
        """Mark steps that read a failed or blocked step's outputs as blocked; returns them."""
        blocked = []
        for j in range(self.run.total):
            if j not in self.state and any(self.state.get(i) in ("failed", "blocked") for i in self.deps[j]):
                self.mark(j, "blocked")
                blocked.append(j)
        return blocked


def run_step_task(project_path: str, label: str, force: bool, blender) -> dict:
    """On a worker: resolve and run one step of a project; the PROJECT.json fields it adds. Called through
    ``cli.worker_task``, the worker's front door, which hands in its ``blender`` tools."""
    from .project import load_project, run_prepared_step

    project = load_project(project_path)
    step = _step(project, label)
    if step.command == "refine":
        from .vp.refine_run import keep_last_refiner

        keep_last_refiner()  # the worker's next refine of this model (a sequence, a chunk) skips loading it
    prepare(project, step)
    return run_prepared_step(step, project.out / "logs" / f"{step.label}.log", blender)


def finish_task(project_path: str, summary: dict, blender) -> dict:
    """On a worker: the project's .blend and report (the Blender layer is loaded where the steps ran)."""
    from .project import load_project

    return finish_project(load_project(project_path), summary, echo=lambda _text: None, blender=blender)


def refine_chunks(project: Project, step: Step, size: int | None) -> list[tuple[int, int]]:
    """The keyframe ranges ``(start, stop)`` of ``size`` keyframes a refine step is split into (its frames
    listed now, once the steps writing them ran); [] when it runs as one task: not a refine step, one that
    sets ``keyframes`` itself, no more than ``size`` keyframes, or a keyframe folder the step itself will
    report as bad."""
    if step.command != "refine" or not size or step.options.get("keyframes"):
        return []
    from .vp.refine_run import list_frames

    try:
        n = len(list_frames(resolved_options(project, step)["frames"]))
    except InputError:
        return []
    return [(a, min(a + size, n)) for a in range(0, n, size)] if n > size else []


def _chunk_folder(project: Project, step: Step, start: int | None = None, stop: int | None = None) -> Path:
    folder = project.out / CHUNK_DIR / step.label
    return folder if start is None else folder / f"{start}-{stop}"


def chunk_step(project: Project, step: Step, start: int, stop: int) -> Step:
    """Keyframes ``start:stop`` of a refine step as a step of their own (outputs in the chunk's folder)."""
    folder = _chunk_folder(project, step, start, stop)
    options = {k: v for k, v in step.options.items() if k != "colmap"}  # the merge writes the model
    options.update(keyframes=f"{start}:{stop}", out=str(folder / "REFINED.txt"),
                   report=str(folder / "REPORT.json"))
    return Step(step.index, step.command, options, label=f"{step.label}#{start}-{stop}",
                sequence=step.sequence)


def _step(project: Project, label: str) -> Step:
    return next(s for s in project.steps if s.label == label)


def run_chunk_task(project_path: str, label: str, start: int, stop: int, blender) -> dict:
    """On a worker: refine keyframes ``start:stop`` of a project's refine step into the chunk's folder."""
    from .project import load_project, run_prepared_step
    from .vp.refine_run import keep_last_refiner

    keep_last_refiner()  # the worker's other chunks of this model skip loading it
    project = load_project(project_path)
    chunk = chunk_step(project, _step(project, label), start, stop)
    prepare(project, chunk)
    return run_prepared_step(chunk, _chunk_folder(project, _step(project, label), start, stop) / "refine.log",
                             blender)


def merge_chunks_task(project_path: str, label: str, ranges: list[tuple[int, int]], blender) -> dict:
    """On a worker: the refine step's outputs from its chunks' reports, as a serial run writes them (one
    transaction: all or none); its log is the chunks' logs one after the other; the chunks' folder goes."""
    from .fileio import output_transaction, read_json, write_text
    from .project import load_project
    from .vp.refine_run import write_merged

    t0 = time.perf_counter()
    project = load_project(project_path)
    step = _step(project, label)
    options = resolved_options(project, step)
    folders = [_chunk_folder(project, step, a, b) for a, b in ranges]
    try:
        reports = [read_json(f / "REPORT.json", "refine chunk report") for f in folders]
        with output_transaction():
            write_merged(reports, options["poses"], options["intrinsics"], options["out"],
                         options.get("report"), options.get("colmap"))
            logs = [f / "refine.log" for f in folders]
            write_text(project.out / "logs" / f"{label}.log",
                       "".join(p.read_text(encoding="utf-8") for p in logs if p.is_file()))
    except BimlocError as exc:
        return {"status": "failed", "seconds": time.perf_counter() - t0,
                "error": f"step[{step.index}] ({step.command}): merging its keyframe chunks: {exc}"}
    shutil.rmtree(_chunk_folder(project, step), ignore_errors=True)
    with contextlib.suppress(OSError):  # another refine step's chunks may still be there
        (project.out / CHUNK_DIR).rmdir()
    return {"status": "ran", "seconds": time.perf_counter() - t0, "ran_at": time.time(), "returncode": 0}


def _remote(function_name: str):
    """A function pickled by value that calls ``bimloc_addon.cli.worker_task(<function_name>, …)`` on the
    worker (the worker's front door: it hands the task its Blender tools): inside Blender this package is
    ``bl_ext.<repo>.bimloc.bimloc_addon``, a name workers that have the engine as plain ``bimloc_addon``
    could not import."""
    namespace = {"__name__": "bimloc_remote"}
    exec(
        "def call(*args):\n"
        "    import importlib\n"
        "    module = importlib.import_module('bimloc_addon.cli')\n"
        f"    return module.worker_task({function_name!r}, *args)\n",
        namespace,
    )
    return namespace["call"]


class BatchProgress:
    """Counts of the batch's steps and an ETA, as one line per project and one overall (``seconds``: the
    steps' time so far, added by the driver)."""

    def __init__(self, projects: list[_ProjectTasks], workers: int):
        self.workers, self.t0, self.seconds = max(1, workers), time.perf_counter(), 0.0
        self.total = sum(t.run.total for t in projects)
        self.overall = projects[0].overall if projects else Counter()

    def line(self, tasks: _ProjectTasks | None = None) -> str:
        counts, total = (tasks.counts, tasks.run.total) if tasks else (self.overall, self.total)
        ran, skipped, running = counts["ran"], counts["skipped"], counts["running"]
        failed = counts["failed"] + counts["blocked"]
        left = total - ran - skipped - failed
        text = f"{ran + skipped}/{total} done ({skipped} up to date), {running} running, {failed} failed"
        if tasks is None and ran and left:
            text += f", ETA {self.seconds / ran * left / self.workers:.0f} s"
        return f"batch {tasks.name if tasks else 'all'}: {text}"


def connect(workers: int | None, scheduler: str | None):
    """(Dask client, LocalCluster or None): the scheduler at ``scheduler``, else a LocalCluster of
    ``workers`` processes (one thread each) started here with ``worker_environment``."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        from .deps import DASK_HINT

        raise InputError(f"running on workers needs Dask distributed: {DASK_HINT}") from None
    if scheduler:
        try:
            return Client(scheduler, timeout=5), None
        except (OSError, TimeoutError) as exc:
            raise InputError(f"--scheduler {scheduler}: no Dask scheduler answered ({exc})") from None
    import dask

    with dask.config.set({"distributed.nanny.pre-spawn-environ": worker_environment(workers or 1)}):
        cluster = LocalCluster(
            n_workers=workers or 1, threads_per_worker=1, processes=True, dashboard_address=":0",
            silence_logs=logging.ERROR,
        )
    return Client(cluster), cluster


def worker_environment(workers: int) -> dict:
    """Environment for a LocalCluster's worker processes, set before they start. Dask's default caps
    native threads at 1 and sets MALLOC_TRIM_THRESHOLD_, which makes glibc map and unmap every large
    array: a refine then took 3.8x the page faults and 1.35x the CPU time of the same refine in-process.
    Here the threads of numpy/OpenMP are the cores shared out among the workers, and malloc keeps its
    defaults."""
    threads = str(max(1, (os.cpu_count() or 1) // workers))
    return {"MALLOC_TRIM_THRESHOLD_": None, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads,
            "OPENBLAS_NUM_THREADS": threads}


def dashboard_address(client) -> str | None:
    """The dashboard's address when the scheduler serves one (it needs bokeh)."""
    port = client.scheduler_info().get("services", {}).get("dashboard")
    if not port:
        return None
    host = client.scheduler.address.split("://")[-1].rsplit(":", 1)[0]
    return f"http://{host}:{port}/status"


def run_batch(
    paths, workers: int | None = None, scheduler: str | None = None, force: bool = False,
    only: list[str] | None = None, echo=print, client=None, stop: threading.Event | None = None,
    refine_chunk: int | None = None,
) -> list[dict]:
    """Run every project's steps on Dask workers; returns each project's PROJECT.json summary (with its
    ``status``: done, failed or cancelled). ``client``: an existing ``dask.distributed.Client`` (tests);
    ``stop``: once set, no further step is submitted and those in flight are cancelled; ``refine_chunk``:
    keyframes per task of a refine step (None: one task per step).
    """
    projects, overall = [], Counter()
    for path in paths:
        run = ProjectRun(path, force, only, echo=lambda _text: None)
        projects.append(_ProjectTasks(run, step_dependencies(run.project), overall))
    outs = [p.run.project.out for p in projects]
    if len(set(outs)) != len(outs):
        raise InputError("two projects write to the same out folder: " + ", ".join(map(str, outs)))
    own = client is None
    cluster = None
    if own:
        client, cluster = connect(workers, scheduler)
    try:
        n_workers = len(client.scheduler_info().get("workers", {})) or (workers or 1)
        link = dashboard_address(client)
        echo(f"batch: {len(projects)} project(s) on {n_workers} worker(s) at {client.scheduler.address}"
             + (f", dashboard {link}" if link else ""))
        return _Driver(client, BatchProgress(projects, n_workers), force, echo,
                       stop or threading.Event(), refine_chunk).run(projects)
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()


@dataclass
class _Task:
    """What a future belongs to: a project's ``step`` (position ``j``, its PROJECT.json ``entry``), one
    ``chunk`` of a split refine step (``record``: its entry in the step's ``chunks``), the ``merge`` of
    those chunks, or the project's ``finish``."""

    kind: str
    tasks: _ProjectTasks
    j: int | None = None
    entry: dict | None = None
    record: dict | None = None


class _Driver:
    """The batch driver's loop: submit every project's ready steps, record each result as it comes back,
    submit what it unblocks (``owner``: each future's ``_Task``)."""

    def __init__(self, client, progress: BatchProgress, force: bool, echo, stop: threading.Event,
                 refine_chunk: int | None = None):
        from dask.distributed import as_completed

        self.client, self.progress, self.force, self.echo, self.stop = client, progress, force, echo, stop
        self.refine_chunk = refine_chunk
        self.remote = {name: _remote(name) for name in
                       ("run_step_task", "run_chunk_task", "merge_chunks_task", "finish_task")}
        self.pending = as_completed()
        self.owner: dict = {}

    def run(self, projects: list[_ProjectTasks]) -> list[dict]:
        for tasks in projects:
            self.submit_ready(tasks)
            self.echo(self.progress.line(tasks))
        for future in self.pending:
            if self.stop.is_set():
                self.client.cancel([f for f in self.owner if f is not future])
            task = self.owner.pop(future)
            result = self._result(future)
            if task.kind == "finish":
                self._finished(task.tasks, result)
                continue
            if task.kind == "chunk":
                self._chunk_finished(task, result)
                continue
            if task.kind == "merge":  # the step's time is its chunks' and the merge's
                result["seconds"] = result.get("seconds", 0.0) + sum(
                    c.get("seconds", 0.0) for c in task.entry["chunks"] if c["status"] == "ran")
            self._step_finished(task.tasks, task.j, task.entry, result)
            self.submit_ready(task.tasks)
            self.echo(self.progress.line(task.tasks) + " · " + self.progress.line())
        return [t.run.summary for t in projects]

    def _submit(self, function_name: str, key: str, *args, owner: _Task) -> None:
        future = self.client.submit(self.remote[function_name], *args, pure=False,
                                    key=f"{key}-{time.monotonic_ns()}")
        self.owner[future] = owner
        self.pending.add(future)

    def _close(self, tasks: _ProjectTasks, fields: dict) -> None:
        tasks.run.summary.update(fields)
        write_json(tasks.run.state_path, tasks.run.summary)
        self.echo(f"batch {tasks.name}: {tasks.run.summary['status']}")

    def submit_ready(self, tasks: _ProjectTasks) -> None:
        """Skip the fresh ready steps, submit the others; once all are done, the project's finish task."""
        if self.stop.is_set():
            if not tasks.count("running") and not tasks.run.summary.get("finished_at"):
                tasks.run.summary["finished_at"] = time.time()
                self._close(tasks, {"status": "cancelled"})
            return
        project = tasks.run.project
        for j in tasks.ready():
            step: Step = project.steps[j]
            entry, skip = tasks.run.plan(step)
            if skip:
                tasks.mark(j, "skipped")
                tasks.run.record(step, entry)
                continue
            tasks.mark(j, "running")
            ranges = refine_chunks(project, step, self.refine_chunk)
            if ranges:
                self._submit_chunks(tasks, j, entry, ranges)
                continue
            self._submit("run_step_task", f"{tasks.name}-{step.label}", str(project.path), step.label,
                         self.force, owner=_Task("step", tasks, j, entry))
        if tasks.ready():  # skipping made more steps ready
            self.submit_ready(tasks)
        elif tasks.finished and not tasks.run.summary.get("finished_at"):
            tasks.run.summary["finished_at"] = time.time()  # once per project
            if tasks.count("failed", "blocked"):  # as a serial run: no .blend or report after a failure
                self._close(tasks, {"status": "failed"})
                return
            if not project.blend and not project.report:  # nothing to build: no round trip to a worker
                self._close(tasks, {"status": "done"})
                return
            self._submit("finish_task", f"{tasks.name}-finish", str(project.path), tasks.run.summary,
                         owner=_Task("finish", tasks))

    def _submit_chunks(self, tasks: _ProjectTasks, j: int, entry: dict, ranges) -> None:
        """A refine step as one task per keyframe chunk (a chunk still fresh from an earlier run is
        skipped); the step's entry, ``running`` with its ``chunks``, goes to PROJECT.json now."""
        project, step = tasks.run.project, tasks.run.project.steps[j]
        previous = {c.get("keyframes"): c for c in tasks.run.previous.get(step.label, {}).get("chunks", [])}
        entry.update(status="running", chunks=[])
        for start, stop in ranges:
            chunk = chunk_step(project, step, start, stop)
            prepare(project, chunk)
            record = {"keyframes": f"{start}:{stop}", "digest": step_digest(chunk), "status": "running"}
            old = previous.get(record["keyframes"])
            if not self.force and is_fresh(chunk, old):
                record.update(status="skipped", seconds=old.get("seconds", 0.0), ran_at=old.get("ran_at"))
            else:
                self._submit("run_chunk_task", f"{tasks.name}-{chunk.label}", str(project.path), step.label,
                             start, stop, owner=_Task("chunk", tasks, j, entry, record))
            entry["chunks"].append(record)
        tasks.run.record(step, entry)
        self._merge_when_done(tasks, j, entry)

    def _chunk_finished(self, task: _Task, result: dict) -> None:
        """A chunk came back: recorded in its step's entry (PROJECT.json); the last one starts the merge."""
        task.record.update(result)
        task.record.pop("returncode", None)
        step = task.tasks.run.project.steps[task.j]
        task.tasks.run.record(step, task.entry)
        chunks = task.entry["chunks"]
        done = sum(c["status"] in ("ran", "skipped") for c in chunks)
        self.echo(f"batch {task.tasks.name}: {step.label} keyframe chunks {done}/{len(chunks)} done")
        self._merge_when_done(task.tasks, task.j, task.entry)

    def _merge_when_done(self, tasks: _ProjectTasks, j: int, entry: dict) -> None:
        chunks = entry["chunks"]
        if any(c["status"] == "running" for c in chunks):
            return
        step = tasks.run.project.steps[j]
        bad = next((c for c in chunks if c["status"] == "failed"), None) or next(
            (c for c in chunks if c["status"] == "cancelled"), None)
        if bad is None:
            ranges = [tuple(int(v) for v in c["keyframes"].split(":")) for c in chunks]
            self._submit("merge_chunks_task", f"{tasks.name}-{step.label}-merge", str(tasks.run.project.path),
                         step.label, ranges, owner=_Task("merge", tasks, j, entry))
            return
        seconds = sum(c.get("seconds", 0.0) for c in chunks if c["status"] == "ran")
        error = f"keyframes {bad['keyframes']}: {bad.get('error', bad['status'])}"
        self._step_finished(tasks, j, entry, {"status": bad["status"], "seconds": seconds, "error": error})
        self.submit_ready(tasks)
        self.echo(self.progress.line(tasks) + " · " + self.progress.line())

    @staticmethod
    def _result(future) -> dict:
        try:
            return future.result()
        except BaseException as exc:  # a bug in a step, a worker lost too often, or cancelled: recorded
            if isinstance(exc, KeyboardInterrupt | SystemExit):
                raise
            status = "cancelled" if future.cancelled() else "failed"
            return {"status": status, "seconds": 0.0, "error": f"{type(exc).__name__}: {exc}"}

    def _finished(self, tasks: _ProjectTasks, result: dict) -> None:
        """The project's finish task came back: its status (done, failed or cancelled)."""
        if result.get("status") in ("failed", "cancelled"):
            self._close(tasks, {"status": result["status"], "error": result["error"]})
        else:
            self._close(tasks, {**result, "status": "done"})

    def _step_finished(self, tasks: _ProjectTasks, j: int, entry: dict, result: dict) -> None:
        """A step came back: record it; a failure blocks the steps that read its outputs."""
        step = tasks.run.project.steps[j]
        entry.update(result)
        tasks.mark(j, entry["status"])
        self.progress.seconds += entry.get("seconds", 0.0)
        tasks.run.record(step, entry)
        if entry["status"] == "failed":
            self.echo(f"batch {tasks.name}: {step.label} failed: {entry['error']}")
            for k in tasks.block_dependents():
                label = tasks.run.project.steps[k].label
                tasks.run.record(tasks.run.project.steps[k], {"label": label, "status": "blocked",
                                 "error": f"needs the outputs of {step.label}, which failed"})


class BackgroundBatch:
    """``run_batch`` in a thread, for a UI that polls: ``line`` (the latest progress line), ``done`` and
    ``total`` (steps), ``finished``, ``summaries`` or ``error`` once finished; ``cancel()`` stops it."""

    def __init__(self, paths, scheduler: str | None = None, workers: int | None = None, force: bool = False,
                 refine_chunk: int | None = None):
        self.line, self.done, self.total = "starting…", 0, 0
        self.summaries: list[dict] | None = None
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(list(paths), scheduler, workers, force, refine_chunk), daemon=True
        )
        self._thread.start()

    def _echo(self, text: str) -> None:
        self.line = text
        if text.startswith("batch all: ") or (text.startswith("batch ") and " · batch all: " in text):
            counts = text.rsplit("batch all: ", 1)[1].split(" ", 1)[0]
            self.done, self.total = (int(n) for n in counts.split("/"))

    def _run(self, paths, scheduler, workers, force, refine_chunk) -> None:
        try:
            self.summaries = run_batch(paths, workers=workers, scheduler=scheduler, force=force,
                                       refine_chunk=refine_chunk, echo=self._echo, stop=self._stop)
        except Exception as exc:  # shown in the UI; a bug still has its type in the message
            self.error = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"

    @property
    def finished(self) -> bool:
        return not self._thread.is_alive()

    def cancel(self) -> None:
        self._stop.set()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)
