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
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError
from .fileio import write_json
from .project import Project, ProjectRun, Step, finish_project, referenced_paths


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
    """One project's run in the batch: its ProjectRun (state, PROJECT.json) and where each step stands."""

    run: ProjectRun
    deps: dict[int, set[int]]
    state: dict[int, str] = field(default_factory=dict)  # position -> running|ran|skipped|failed|blocked
    seconds: float = 0.0

    @property
    def name(self) -> str:
        return self.run.project.name

    def count(self, *states) -> int:
        return sum(s in states for s in self.state.values())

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
                self.state[j] = "blocked"
                blocked.append(j)
        return blocked


def run_step_task(project_path: str, label: str, force: bool, blender) -> dict:
    """On a worker: resolve and run one step of a project; the PROJECT.json fields it adds. Called through
    ``cli.worker_task``, the worker's front door, which hands in its ``blender`` tools."""
    from .project import load_project, prepare, run_prepared_step

    project = load_project(project_path)
    step = next(s for s in project.steps if s.label == label)
    prepare(project, step)
    return run_prepared_step(step, project.out / "logs" / f"{step.label}.log", blender)


def finish_task(project_path: str, summary: dict, blender) -> dict:
    """On a worker: the project's .blend and report (the Blender layer is loaded where the steps ran)."""
    from .project import load_project

    return finish_project(load_project(project_path), summary, echo=lambda _text: None, blender=blender)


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
    """Counts of the batch's steps and an ETA, as one line per project and one overall."""

    def __init__(self, projects: list[_ProjectTasks], workers: int):
        self.projects, self.workers, self.t0 = projects, max(1, workers), time.perf_counter()

    def line(self, tasks: _ProjectTasks | None = None) -> str:
        group = [tasks] if tasks else self.projects
        total = sum(t.run.total for t in group)
        ran, skipped = sum(t.count("ran") for t in group), sum(t.count("skipped") for t in group)
        running = sum(t.count("running") for t in group)
        failed = sum(t.count("failed", "blocked") for t in group)
        left = total - ran - skipped - failed
        text = f"{ran + skipped}/{total} done ({skipped} up to date), {running} running, {failed} failed"
        if tasks is None and ran and left:
            per_step = sum(t.seconds for t in self.projects) / ran
            text += f", ETA {per_step * left / self.workers:.0f} s"
        return f"batch {tasks.name if tasks else 'all'}: {text}"


def _client(workers: int | None, scheduler: str | None):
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
    cluster = LocalCluster(
        n_workers=workers or 1, threads_per_worker=1, processes=True, dashboard_address=":0",
        silence_logs=logging.ERROR,
    )
    return Client(cluster), cluster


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
) -> list[dict]:
    """Run every project's steps on Dask workers; returns each project's PROJECT.json summary (with its
    ``status``: done, failed or cancelled). ``client``: an existing ``dask.distributed.Client`` (tests);
    ``stop``: once set, no further step is submitted and those in flight are cancelled.
    """
    projects = []
    for path in paths:
        run = ProjectRun(path, force, only, echo=lambda _text: None)
        projects.append(_ProjectTasks(run, step_dependencies(run.project)))
    outs = [p.run.project.out for p in projects]
    if len(set(outs)) != len(outs):
        raise InputError("two projects write to the same out folder: " + ", ".join(map(str, outs)))
    own = client is None
    cluster = None
    if own:
        client, cluster = _client(workers, scheduler)
    try:
        n_workers = len(client.scheduler_info().get("workers", {})) or (workers or 1)
        link = dashboard_address(client)
        echo(f"batch: {len(projects)} project(s) on {n_workers} worker(s) at {client.scheduler.address}"
             + (f", dashboard {link}" if link else ""))
        return _Driver(client, BatchProgress(projects, n_workers), force, echo,
                       stop or threading.Event()).run(projects)
    finally:
        if own:
            client.close()
            if cluster is not None:
                cluster.close()


class _Driver:
    """The batch driver's loop: submit every project's ready steps, record each result as it comes back,
    submit what it unblocks (the futures of step and finish tasks, and what each belongs to)."""

    def __init__(self, client, progress: BatchProgress, force: bool, echo, stop: threading.Event):
        from dask.distributed import as_completed

        self.client, self.progress, self.force, self.echo, self.stop = client, progress, force, echo, stop
        self.run_step, self.finish = _remote("run_step_task"), _remote("finish_task")
        self.pending = as_completed()
        # future -> (project tasks, step position, entry), or (project tasks, None, None) for its finish
        self.owner = {}

    def run(self, projects: list[_ProjectTasks]) -> list[dict]:
        for tasks in projects:
            self.submit_ready(tasks)
            self.echo(self.progress.line(tasks))
        for future in self.pending:
            if self.stop.is_set():
                self.client.cancel([f for f in self.owner if f is not future])
            tasks, j, entry = self.owner.pop(future)
            result = self._result(future)
            if j is None:
                self._finished(tasks, result)
                continue
            self._step_finished(tasks, j, entry, result)
            self.submit_ready(tasks)
            self.echo(self.progress.line(tasks) + " · " + self.progress.line())
        return [t.run.summary for t in projects]

    def _submit(self, function, key: str, *args, owner) -> None:
        future = self.client.submit(function, *args, pure=False, key=f"{key}-{time.monotonic_ns()}")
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
        for j in tasks.ready():
            step: Step = tasks.run.project.steps[j]
            entry, skip = tasks.run.plan(step)
            if skip:
                tasks.state[j] = "skipped"
                tasks.run.record(step, entry)
                continue
            tasks.state[j] = "running"
            self._submit(self.run_step, f"{tasks.name}-{step.label}", str(tasks.run.project.path), step.label,
                         self.force, owner=(tasks, j, entry))
        if tasks.ready():  # skipping made more steps ready
            self.submit_ready(tasks)
        elif tasks.finished and not tasks.run.summary.get("finished_at"):
            tasks.run.summary["finished_at"] = time.time()  # once per project
            if tasks.count("failed", "blocked"):  # as a serial run: no .blend or report after a failure
                self._close(tasks, {"status": "failed"})
                return
            self._submit(self.finish, f"{tasks.name}-finish", str(tasks.run.project.path), tasks.run.summary,
                         owner=(tasks, None, None))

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
        tasks.state[j] = entry["status"]
        tasks.seconds += entry.get("seconds", 0.0)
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

    def __init__(self, paths, scheduler: str | None = None, workers: int | None = None, force: bool = False):
        self.line, self.done, self.total = "starting…", 0, 0
        self.summaries: list[dict] | None = None
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(list(paths), scheduler, workers, force), daemon=True
        )
        self._thread.start()

    def _echo(self, text: str) -> None:
        self.line = text
        if text.startswith("batch all: ") or (text.startswith("batch ") and " · batch all: " in text):
            counts = text.rsplit("batch all: ", 1)[1].split(" ", 1)[0]
            self.done, self.total = (int(n) for n in counts.split("/"))

    def _run(self, paths, scheduler, workers, force) -> None:
        try:
            self.summaries = run_batch(paths, workers=workers, scheduler=scheduler, force=force,
                                       echo=self._echo, stop=self._stop)
        except Exception as exc:  # shown in the UI; a bug still has its type in the message
            self.error = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"

    @property
    def finished(self) -> bool:
        return not self._thread.is_alive()

    def cancel(self) -> None:
        self._stop.set()

    def join(self, timeout: float | None = None) -> None:
        self._thread.join(timeout)
