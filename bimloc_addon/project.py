"""Batch projects: a TOML file naming the inputs and the steps, run headless with skipping of fresh steps.

A project file::

    [project]
    name = "corridor"
    out = "../out/corridor"      # relative to this file (default: out/<name> beside it)
    report = true                # write <out>/report/report.html at the end
    blend = "corridor.blend"     # save the Blender scene (needs bpy); "" to skip

    [[step]]
    run = "synth"                # any command of `python -m bimloc_addon` (cli.COMMANDS) but `run`
    preset = "corridor"          # its options, named as in --help with '-' or '_'
    small = true
    out = "scene"                # outputs (`out`, `*_out`, `report`, …) go under the project's out folder

    [[step]]
    run = "camera-info"
    file = "{out}/scene/intrinsics.json"   # {out} = the out folder, {project} = this file's folder
    out = "K.json"

    [[sequence]]                 # optional: steps naming {sequence.…} run once per sequence
    name = "day1"                # its outputs go under <out>/day1/ ({seq_out}); label NN-command@day1
    frames = "/data/day1/rgb"    # any other field is a string {sequence.frames}

Each step runs in this process through its command's ``run(args)``; its output goes to
``<out>/logs/NN-<command>.log`` as well. A step is skipped when its outputs exist, are newer than its
inputs (files and folders its options name) and its options are unchanged since its last run. Every bad
field raises InputError naming it (``step[2].presett``) and what is expected; unknown fields are errors
here, not ignored, because a misspelt option would silently fall back to its default. Progress and the
per-step results go to ``<out>/PROJECT.json`` (read by the report).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib
import io
import json
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .cli import is_output
from .errors import BimlocError, InputError
from .fileio import write_json
from .formats.values import read_text
from .options import Option, Options, command_options

PROJECT_KEYS = {"name": str, "out": str, "report": bool, "blend": str}
SEQUENCE_MARKERS = ("{sequence.", "{seq_out}")
STATE_FILE = "PROJECT.json"
# Commands a project cannot run as a step.
NOT_STEPS = {"run"}
# Which sidebar step a command's success is recorded under in the saved .blend.
WORKFLOW_STEP = {
    "camera-info": "capture",
    "align": "align",
    "render-keyframes": "keyframes",
    "refine": "refine",
    "detect-vps": "refine",
    "localize-lidar": "lidar",
    "place-objects": "objects",
}


@dataclass
class Step:
    """One ``[[step]]``: the command, its options as given, and where it sits in the file."""

    index: int
    command: str
    options: dict
    label: str = ""
    sequence: dict | None = None  # the [[sequence]] table this copy of the step runs for
    argv: list[str] = field(default_factory=list)
    inputs: list[Path] = field(default_factory=list)
    outputs: list[Path] = field(default_factory=list)

    def __post_init__(self):
        suffix = f"@{self.sequence['name']}" if self.sequence else ""
        self.label = self.label or f"{self.index:02d}-{self.command}{suffix}"


@dataclass
class Project:
    path: Path
    name: str
    out: Path
    report: bool
    blend: str
    steps: list[Step]


def _commands() -> dict:
    from .cli import COMMANDS

    return {name: spec for name, spec in COMMANDS.items() if name not in NOT_STEPS}


def _options(command: str) -> Options:
    """The command's options as its ``add_arguments`` declares them (the CLI's parser is built from the
    same record)."""
    return command_options(importlib.import_module(_commands()[command].module, __package__))


def _actions(command: str) -> dict[str, Option]:
    """Option name (dest) -> its declaration."""
    return _options(command).by_dest()


def _is_output(dest: str) -> bool:
    """Options that name files a command writes: ``out``, ``*_out``, --report, --deviations, --bcf,
    --colmap, --blend (one list with the CLI's guard)."""
    return is_output(dest)


def _check_value(where: str, action: Option, value):
    """The value as the command's option wants it, or InputError naming ``where``."""
    if action.flag:
        if not isinstance(value, bool):
            raise InputError(f"{where} = {value!r}: expected true or false")
        return value
    if isinstance(value, bool) or isinstance(value, list | dict):
        raise InputError(f"{where} = {value!r}: expected {action.expected()}")
    if action.type is int and not isinstance(value, int):
        raise InputError(f"{where} = {value!r}: expected an integer")
    if action.type is float and not isinstance(value, int | float):
        raise InputError(f"{where} = {value!r}: expected a number")
    if action.type in (None, str) and not isinstance(value, str | int | float):
        raise InputError(f"{where} = {value!r}: expected a string")
    if action.choices and value not in action.choices:
        raise InputError(f"{where} = {value!r}: expected {action.expected()}")
    return value


def load_project(path) -> Project:
    """Parse and validate a project file (commands, option names, types, choices, required options)."""
    path = Path(path).resolve()
    if not path.is_file():
        raise InputError(f"{path}: project file not found")
    try:
        data = tomllib.loads(read_text(path, "project file"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    unknown = set(data) - {"project", "step", "sequence"}
    if unknown:
        raise InputError(
            f"{path}: unknown table {sorted(unknown)[0]!r}; expected [project], [[step]] and [[sequence]]"
        )
    head = data.get("project", {})
    if not isinstance(head, dict):
        raise InputError(f"{path}: project must be a table [project]")
    for key, value in head.items():
        if key not in PROJECT_KEYS:
            raise InputError(
                f"{path}: project.{key}: unknown field; expected one of {', '.join(PROJECT_KEYS)}"
            )
        if not isinstance(value, PROJECT_KEYS[key]):
            kind = {str: "a string", bool: "true or false"}[PROJECT_KEYS[key]]
            raise InputError(f"{path}: project.{key} = {value!r}: expected {kind}")
    name = head.get("name", path.stem)
    out = (path.parent / head.get("out", f"out/{name}")).resolve()
    raw_steps = data.get("step", [])
    if not isinstance(raw_steps, list) or not raw_steps:
        raise InputError(f'{path}: no steps: expected one or more [[step]] tables with run = "<command>"')
    commands = _commands()
    sequences = _sequences(path, data.get("sequence"))
    steps = []
    for i, raw in enumerate(raw_steps, 1):
        where = f"{path}: step[{i}]"
        if not isinstance(raw, dict):
            raise InputError(f"{where}: expected a table [[step]]")
        command = raw.get("run")
        if not isinstance(command, str) or command not in commands:
            raise InputError(f"{where}.run = {command!r}: expected one of {', '.join(sorted(commands))}")
        actions = _actions(command)
        options = {}
        for key, value in raw.items():
            if key == "run":
                continue
            dest = key.replace("-", "_")
            if dest not in actions and dest + "_" in actions:
                dest += "_"  # options named after Python keywords (--global -> global_)
            if dest not in actions:
                names = ", ".join(sorted(a.lstrip("-") for a in _option_names(actions)))
                raise InputError(f"{where}.{key}: unknown option of {command!r}; expected one of {names}")
            per_sequence = isinstance(value, str) and any(m in value for m in SEQUENCE_MARKERS)
            # A value naming a sequence field is checked once that field is filled in, below.
            options[dest] = value if per_sequence else _check_value(f"{where}.{key}", actions[dest], value)
        for dest, action in actions.items():
            if action.required and dest not in options:
                raise InputError(f"{where}: {command!r} needs {dest.rstrip('_')} ({action.expected()})")
        if any(isinstance(v, str) and any(m in v for m in SEQUENCE_MARKERS) for v in options.values()):
            if not sequences:
                raise InputError(f"{where}: names {{sequence.…}} or {{seq_out}} but no [[sequence]] is given")
            for seq in sequences:
                filled = {}
                for dest, value in options.items():
                    _check_sequence_fields(where, value, seq)
                    if isinstance(value, str) and "{sequence." in value:
                        value = _fill_sequence_fields(value, seq)
                        value = _check_value(f"{where}.{dest} ({seq['name']})", actions[dest], value)
                    filled[dest] = value
                steps.append(Step(i, command, filled, sequence=seq))
        else:
            steps.append(Step(i, command, options))
    project = Project(path, name, out, head.get("report", True), head.get("blend", ""), steps)
    _check_outputs(project)
    return project


def _check_outputs(project: Project) -> None:
    """Every step's outputs stay inside the out folder, and no two steps (or options) write one path."""
    seen: dict[Path, str] = {}
    if project.blend:
        blend = (project.out / project.blend).resolve()
        if not blend.is_relative_to(project.out) or blend == project.out:
            raise InputError(f"{project.path}: project.blend = {project.blend!r}: outputs must stay inside "
                             f"the project's out folder {project.out}")
        seen[blend] = "project.blend"
    for step in project.steps:
        for dest, value in step.options.items():
            if not _is_output(dest) or not isinstance(value, str) or not value:
                continue
            where = f"{project.path}: step[{step.index}].{dest.rstrip('_')} = {value!r}"
            target = Path(_resolve(project, step, dest, value))
            if target == project.out or not target.is_relative_to(project.out):
                raise InputError(f"{where}: outputs must stay inside the project's out folder {project.out}")
            if target in seen:
                raise InputError(f"{where}: {seen[target]} writes the same path {target}")
            seen[target] = f"step[{step.index}].{dest.rstrip('_')}"


def _sequences(path: Path, raw) -> list[dict]:
    """The [[sequence]] tables: each a unique, filename-safe ``name`` and string or number fields."""
    if raw is None:
        return []
    if not isinstance(raw, list):
        raise InputError(f"{path}: sequence must be an array of tables [[sequence]]")
    sequences, names = [], set()
    for i, seq in enumerate(raw, 1):
        where = f"{path}: sequence[{i}]"
        if not isinstance(seq, dict):
            raise InputError(f"{where}: expected a table [[sequence]]")
        name = seq.get("name")
        if not isinstance(name, str) or not name or not all(c.isalnum() or c in "-_." for c in name):
            raise InputError(f"{where}.name = {name!r}: expected a name of letters, digits, '-', '_', '.'")
        if name in names:
            raise InputError(f"{where}.name = {name!r}: two sequences have this name")
        names.add(name)
        for key, value in seq.items():
            if not isinstance(value, str | int | float) or isinstance(value, bool):
                raise InputError(f"{where}.{key} = {value!r}: expected a string or a number")
        sequences.append(dict(seq))
    return sequences


def _fill_sequence_fields(value: str, seq: dict):
    """``{sequence.KEY}`` replaced by the field; a value that is only that keeps the field's type."""
    for key, field_value in seq.items():
        if value == f"{{sequence.{key}}}":
            return field_value
        value = value.replace(f"{{sequence.{key}}}", str(field_value))
    return value


def _check_sequence_fields(where: str, value, seq: dict) -> None:
    if not isinstance(value, str):
        return
    for part in value.split("{sequence.")[1:]:
        key = part.split("}", 1)[0]
        if key not in seq:
            raise InputError(
                f"{where}: {{sequence.{key}}}: sequence {seq['name']!r} has no field {key!r}; "
                f"it has {', '.join(sorted(seq))}"
            )


def _option_names(actions: dict) -> list[str]:
    return [a.flags[0] for a in actions.values()]


def _expand(project: Project, step: Step, value: str) -> str:
    text = value.replace("{out}", str(project.out)).replace("{project}", str(project.path.parent))
    if step.sequence:
        text = text.replace("{seq_out}", str(project.out / step.sequence["name"]))
    return text


def _resolve(project: Project, step: Step, dest: str, value):
    """Paths: outputs under the out folder (a sequence's under <out>/<name>); {out}, {project} and
    {seq_out} expanded ({sequence.KEY} was filled in by load_project); an existing relative path is
    taken relative to the project file. Other values pass through."""
    if not isinstance(value, str):
        return value
    text = _expand(project, step, value)
    if _is_output(dest):
        base = project.out / step.sequence["name"] if step.sequence else project.out
        return str((base / text).resolve())
    if text != value:
        return str(Path(text).resolve())
    candidate = project.path.parent / text
    return str(candidate.resolve()) if text and candidate.exists() else text


def resolved_options(project: Project, step: Step) -> dict:
    """The step's option values as its command receives them (paths resolved as ``prepare`` does)."""
    return {dest: _resolve(project, step, dest, value) for dest, value in step.options.items()}


def prepare(project: Project, step: Step) -> None:
    """Fill the step's argv, inputs and outputs (paths resolved now, after earlier steps ran)."""
    actions = _actions(step.command)
    argv, inputs, outputs = [], [], []
    positional = []
    for dest, value in step.options.items():
        action = actions[dest]
        value = _resolve(project, step, dest, value)
        if isinstance(value, str) and not action.choices and value:
            p = Path(value)
            if _is_output(dest):
                outputs.append(p)
            elif p.is_absolute() and p.exists():
                inputs.append(p)
        if action.positional:
            positional.append(str(value))
        elif action.flag:
            if value != action.default:
                argv.append(action.flags[0])
        else:
            argv += [action.flags[0], str(value)]
    step.argv, step.inputs, step.outputs = positional + argv, inputs, outputs


def referenced_paths(project: Project, step: Step) -> tuple[list[Path], list[Path]]:
    """The paths a step reads (options naming {out}, {seq_out} or {project}) and writes, whether they
    exist yet or not: what the batch runner orders steps by."""
    reads, writes = [], []
    for dest, value in step.options.items():
        if not isinstance(value, str) or not value:
            continue
        resolved = Path(_resolve(project, step, dest, value))
        if _is_output(dest):
            writes.append(resolved)
        elif _expand(project, step, value) != value:
            reads.append(resolved)
    return reads, writes


def _newest(path: Path) -> float:
    if path.is_dir():
        times = [p.stat().st_mtime for p in path.rglob("*") if p.is_file()]
        return max(times, default=path.stat().st_mtime)
    return path.stat().st_mtime


def _oldest(path: Path) -> float:
    if path.is_dir():
        times = [p.stat().st_mtime for p in path.rglob("*") if p.is_file()]
        return min(times, default=0.0)
    return path.stat().st_mtime


def step_digest(step: Step) -> str:
    return hashlib.sha256(json.dumps([step.command, step.argv], sort_keys=True).encode()).hexdigest()[:16]


def is_fresh(step: Step, previous: dict | None) -> bool:
    """Outputs exist, are newer than every input, and the options are those of the last run."""
    if not step.outputs or previous is None or previous.get("digest") != step_digest(step):
        return False
    if previous.get("status") not in ("ran", "skipped"):
        return False
    if not all(p.exists() for p in step.outputs):
        return False
    oldest_out = min(_oldest(p) for p in step.outputs)
    return all(_newest(p) <= oldest_out for p in step.inputs)


class _Tee(io.TextIOBase):
    def __init__(self, *streams):
        self.streams = streams

    def write(self, text):
        for s in self.streams:
            s.write(text)
        return len(text)

    def flush(self):
        for s in self.streams:
            s.flush()


def _run_command(step: Step, log_path: Path, blender=None) -> int:
    spec = _commands()[step.command]
    module = importlib.import_module(spec.module, __package__)
    if spec.blender and blender is None:
        raise InputError(f"step[{step.index}] ({step.command}) needs Blender: no Blender layer was given")
    parser = command_options(module).parser(f"bimloc {step.command}", spec.help, exit_on_error=False)
    try:
        args = parser.parse_args(step.argv)
    except (argparse.ArgumentError, SystemExit) as exc:
        raise InputError(f"step[{step.index}] ({step.command}): {exc}") from None
    from .cli import run_command

    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "w", encoding="utf-8") as log:
        log.write(f"$ bimloc {step.command} {' '.join(step.argv)}\n")
        with (
            contextlib.redirect_stdout(_Tee(sys.stdout, log)),
            contextlib.redirect_stderr(_Tee(sys.stderr, log)),
        ):
            try:
                return run_command(module, args, blender if spec.blender else None)
            except BimlocError as exc:
                raise type(exc)(f"step[{step.index}] ({step.command}): {exc}") from None


class ProjectRun:
    """A project run, one step at a time: ``next_step()`` runs (or skips) the next step and returns its
    PROJECT.json entry, None when all are done; ``finish()`` writes the .blend and the report.

    The CLI loops over it (``run_project``); the sidebar's modal operator calls one step per timer tick
    so it can show progress and stop between steps on Esc. ``blender``: the Blender layer's tools
    (``blender_bridge.BlenderTools``) for the steps and the .blend that need them.
    """

    def __init__(self, path, force: bool = False, only: list[str] | None = None, echo=print, blender=None):
        self.project = load_project(path)
        self.force, self.only, self.echo, self.blender = force, only, echo, blender
        self.project.out.mkdir(parents=True, exist_ok=True)
        self.state_path = self.project.out / STATE_FILE
        self.previous = {}
        if self.state_path.exists():
            with contextlib.suppress(json.JSONDecodeError, OSError, KeyError, TypeError):
                self.previous = {s["label"]: s for s in json.loads(self.state_path.read_text())["steps"]}
        self.summary = {
            "project": str(self.project.path),
            "name": self.project.name,
            "out": str(self.project.out),
            "started_at": time.time(),
            "steps": [],
        }
        self._entries: dict[int, dict] = {}
        self.done = 0

    @property
    def total(self) -> int:
        return len(self.project.steps)

    def plan(self, step: Step) -> tuple[dict, bool]:
        """Resolve the step's paths now and build its PROJECT.json entry; True when it is to be skipped
        (not selected by ``only``, or fresh) — the entry then already says so."""
        prepare(self.project, step)
        entry = {
            "label": step.label,
            "command": step.command,
            "argv": step.argv,
            "digest": step_digest(step),
            "outputs": [str(p) for p in step.outputs],
            "log": str(self.project.out / "logs" / f"{step.label}.log"),
        }
        wanted = self.only is None or step.command in self.only or step.label in self.only
        if not wanted or (not self.force and is_fresh(step, self.previous.get(step.label))):
            old = self.previous.get(step.label, {})
            entry.update(status="skipped", seconds=old.get("seconds", 0.0), ran_at=old.get("ran_at"))
            return entry, True
        return entry, False

    def record(self, step: Step, entry: dict) -> None:
        """Add (or replace) the step's entry, in the file's step order, and write PROJECT.json."""
        self._entries[self.project.steps.index(step)] = entry
        self.summary["steps"] = [self._entries[k] for k in sorted(self._entries)]
        write_json(self.state_path, self.summary)

    def next_step(self) -> dict | None:
        """Run or skip the next step; raises its error (recorded in PROJECT.json) when it fails."""
        if self.done >= self.total:
            return None
        step = self.project.steps[self.done]
        self.done += 1
        entry, skip = self.plan(step)
        if skip:
            self.record(step, entry)
            self.echo(f"== {step.label}: up to date, skipped")
            return entry
        self.echo(f"== {step.label}: bimloc {step.command} {' '.join(step.argv)}")
        entry.update(run_prepared_step(step, Path(entry["log"]), self.blender))
        self.record(step, entry)
        if entry["status"] == "failed":
            raise InputError(entry["error"])
        return entry

    def finish(self) -> dict:
        """After the last step: PROJECT.json, the .blend and the report; returns the summary."""
        return finish_project(self.project, self.summary, self.echo, self.blender)


def run_prepared_step(step: Step, log_path: Path, blender=None) -> dict:
    """Run a prepared step here; the PROJECT.json fields it adds (status, seconds, error …)."""
    t0 = time.perf_counter()
    try:
        rc = _run_command(step, log_path, blender)
    except BimlocError as exc:
        return {"status": "failed", "seconds": time.perf_counter() - t0, "error": str(exc)}
    result = {"status": "ran" if rc == 0 else "failed", "seconds": time.perf_counter() - t0,
              "ran_at": time.time(), "returncode": rc}
    if rc != 0:
        result["error"] = f"step[{step.index}] ({step.command}) exited with status {rc}; see {log_path}"
    return result


def finish_project(project: Project, summary: dict, echo=print, blender=None) -> dict:
    """PROJECT.json, then the .blend (``blender.save_project_blend``) and the report the project asks for;
    returns the summary."""
    summary["finished_at"] = time.time()
    write_json(project.out / STATE_FILE, summary)
    if project.blend:
        if blender is None:
            raise InputError(f"{project.path}: project.blend = {project.blend!r} needs Blender: no Blender "
                             "layer was given")
        blend = blender.save_project_blend(project.out / project.blend, summary, WORKFLOW_STEP)
        summary["blend"] = str(blend)
        echo(f"== blend: {summary['blend']}")
    if project.report:
        from .report import write_report

        summary["report"] = str(write_report(project.out, project.out / "report"))
        echo(f"== report: {summary['report']}")
    write_json(project.out / STATE_FILE, summary)
    return summary


def run_project(path, force: bool = False, only: list[str] | None = None, echo=print, blender=None) -> dict:
    """Run the project's steps in order (skipping fresh ones), then the .blend and the report.

    Returns the PROJECT.json summary. A step that fails stops the run; the summary records it and the
    error is raised again (InputError etc. with its message). ``blender``: see ``ProjectRun``.
    """
    run = ProjectRun(path, force, only, echo, blender)
    while run.next_step() is not None:
        pass
    return run.finish()

