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

PROJECT_KEYS = {"name": str, "out": str, "report": bool, "blend": str}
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
    argv: list[str] = field(default_factory=list)
    inputs: list[Path] = field(default_factory=list)
    outputs: list[Path] = field(default_factory=list)

    def __post_init__(self):
        self.label = self.label or f"{self.index:02d}-{self.command}"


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


def _parser_for(command: str) -> argparse.ArgumentParser:
    module_name, help_ = _commands()[command]
    module = importlib.import_module(module_name, __package__)
    parser = argparse.ArgumentParser(prog=f"bimloc {command}", description=help_, exit_on_error=False)
    module.add_arguments(parser)
    return parser


def _actions(parser) -> dict[str, argparse.Action]:
    """Option name (dest) -> action, for every option but --help."""
    return {a.dest: a for a in parser._actions if not isinstance(a, argparse._HelpAction)}


def _expected(action: argparse.Action) -> str:
    if isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction):
        return "true or false"
    if action.choices:
        return "one of " + ", ".join(map(repr, action.choices))
    kind = {int: "an integer", float: "a number"}.get(action.type, "a string")
    return kind + (f" ({action.help})" if action.help else "")


def _is_output(dest: str) -> bool:
    """Options that name files a command writes: ``out``, ``*_out``, --report, --deviations, --bcf,
    --colmap, --blend (one list with the CLI's guard)."""
    return is_output(dest)


def _check_value(where: str, action: argparse.Action, value):
    """The value as the command's option wants it, or InputError naming ``where``."""
    flag = isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction)
    if flag:
        if not isinstance(value, bool):
            raise InputError(f"{where} = {value!r}: expected true or false")
        return value
    if isinstance(value, bool) or isinstance(value, list | dict):
        raise InputError(f"{where} = {value!r}: expected {_expected(action)}")
    if action.type is int and not isinstance(value, int):
        raise InputError(f"{where} = {value!r}: expected an integer")
    if action.type is float and not isinstance(value, int | float):
        raise InputError(f"{where} = {value!r}: expected a number")
    if action.type in (None, str) and not isinstance(value, str | int | float):
        raise InputError(f"{where} = {value!r}: expected a string")
    if action.choices and value not in action.choices:
        raise InputError(f"{where} = {value!r}: expected {_expected(action)}")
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
    unknown = set(data) - {"project", "step"}
    if unknown:
        raise InputError(f"{path}: unknown table {sorted(unknown)[0]!r}; expected [project] and [[step]]")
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
    steps = []
    for i, raw in enumerate(raw_steps, 1):
        where = f"{path}: step[{i}]"
        if not isinstance(raw, dict):
            raise InputError(f"{where}: expected a table [[step]]")
        command = raw.get("run")
        if not isinstance(command, str) or command not in commands:
            raise InputError(f"{where}.run = {command!r}: expected one of {', '.join(sorted(commands))}")
        actions = _actions(_parser_for(command))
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
            options[dest] = _check_value(f"{where}.{key}", actions[dest], value)
        for dest, action in actions.items():
            needed = action.required or (not action.option_strings and action.nargs is None)
            if needed and dest not in options:
                raise InputError(f"{where}: {command!r} needs {dest.rstrip('_')} ({_expected(action)})")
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
            target = Path(_resolve(project, dest, value))
            if target == project.out or not target.is_relative_to(project.out):
                raise InputError(f"{where}: outputs must stay inside the project's out folder {project.out}")
            if target in seen:
                raise InputError(f"{where}: {seen[target]} writes the same path {target}")
            seen[target] = f"step[{step.index}].{dest.rstrip('_')}"


def _option_names(actions: dict) -> list[str]:
    return [a.option_strings[0] if a.option_strings else dest for dest, a in actions.items()]


def _resolve(project: Project, dest: str, value):
    """Paths: outputs under the out folder; {out}/{project} expanded; an existing relative path is
    taken relative to the project file. Other values pass through."""
    if not isinstance(value, str):
        return value
    text = value.replace("{out}", str(project.out)).replace("{project}", str(project.path.parent))
    if _is_output(dest):
        return str((project.out / text).resolve())
    if text != value:
        return str(Path(text).resolve())
    candidate = project.path.parent / text
    return str(candidate.resolve()) if text and candidate.exists() else text


def prepare(project: Project, step: Step) -> None:
    """Fill the step's argv, inputs and outputs (paths resolved now, after earlier steps ran)."""
    actions = _actions(_parser_for(step.command))
    argv, inputs, outputs = [], [], []
    positional = []
    for dest, value in step.options.items():
        action = actions[dest]
        value = _resolve(project, dest, value)
        if isinstance(value, str) and not action.choices and value:
            p = Path(value)
            if _is_output(dest):
                outputs.append(p)
            elif p.is_absolute() and p.exists():
                inputs.append(p)
        if not action.option_strings:
            positional.append(str(value))
        elif isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction):
            if value != action.default:
                argv.append(action.option_strings[0])
        else:
            argv += [action.option_strings[0], str(value)]
    step.argv, step.inputs, step.outputs = positional + argv, inputs, outputs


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


def _run_command(step: Step, log_path: Path) -> int:
    module_name, _help = _commands()[step.command]
    module = importlib.import_module(module_name, __package__)
    parser = _parser_for(step.command)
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
                return run_command(module, args)
            except BimlocError as exc:
                raise type(exc)(f"step[{step.index}] ({step.command}): {exc}") from None


class ProjectRun:
    """A project run, one step at a time: ``next_step()`` runs (or skips) the next step and returns its
    PROJECT.json entry, None when all are done; ``finish()`` writes the .blend and the report.

    The CLI loops over it (``run_project``); the sidebar's modal operator calls one step per timer tick
    so it can show progress and stop between steps on Esc.
    """

    def __init__(self, path, force: bool = False, only: list[str] | None = None, echo=print):
        self.project = load_project(path)
        self.force, self.only, self.echo = force, only, echo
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
        self.done = 0

    @property
    def total(self) -> int:
        return len(self.project.steps)

    def next_step(self) -> dict | None:
        """Run or skip the next step; raises its error (recorded in PROJECT.json) when it fails."""
        if self.done >= self.total:
            return None
        step = self.project.steps[self.done]
        self.done += 1
        prepare(self.project, step)
        entry = {
            "label": step.label,
            "command": step.command,
            "argv": step.argv,
            "digest": step_digest(step),
            "outputs": [str(p) for p in step.outputs],
            "log": str(self.project.out / "logs" / f"{step.label}.log"),
        }
        self.summary["steps"].append(entry)
        wanted = self.only is None or step.command in self.only or step.label in self.only
        if not wanted or (not self.force and is_fresh(step, self.previous.get(step.label))):
            old = self.previous.get(step.label, {})
            entry.update(status="skipped", seconds=old.get("seconds", 0.0), ran_at=old.get("ran_at"))
            self.echo(f"== {step.label}: up to date, skipped")
            return entry
        self.echo(f"== {step.label}: bimloc {step.command} {' '.join(step.argv)}")
        t0 = time.perf_counter()
        try:
            rc = _run_command(step, Path(entry["log"]))
        except BimlocError as exc:
            entry.update(status="failed", seconds=time.perf_counter() - t0, error=str(exc))
            write_json(self.state_path, self.summary)
            raise
        entry.update(status="ran" if rc == 0 else "failed", seconds=time.perf_counter() - t0,
                     ran_at=time.time(), returncode=rc)
        write_json(self.state_path, self.summary)
        if rc != 0:
            raise InputError(f"step[{step.index}] ({step.command}) exited with status {rc}; "
                             f"see {entry['log']}")
        return entry

    def finish(self) -> dict:
        """After the last step: PROJECT.json, the .blend and the report; returns the summary."""
        project, summary = self.project, self.summary
        summary["finished_at"] = time.time()
        write_json(self.state_path, summary)
        if project.blend:
            summary["blend"] = str(write_blend(project, summary))
            self.echo(f"== blend: {summary['blend']}")
        if project.report:
            from .report import write_report

            summary["report"] = str(write_report(project.out, project.out / "report"))
            self.echo(f"== report: {summary['report']}")
        write_json(self.state_path, summary)
        return summary


def run_project(path, force: bool = False, only: list[str] | None = None, echo=print) -> dict:
    """Run the project's steps in order (skipping fresh ones), then the .blend and the report.

    Returns the PROJECT.json summary. A step that fails stops the run; the summary records it and the
    error is raised again (InputError etc. with its message).
    """
    run = ProjectRun(path, force, only, echo)
    while run.next_step() is not None:
        pass
    return run.finish()


def write_blend(project: Project, summary: dict) -> Path:
    """Save a .blend recording each step's state in the sidebar (needs bpy; the Blender layer does it)."""
    from .blender_bridge import blender_layer

    layer = blender_layer()
    return importlib.import_module(layer.__name__ + ".operators.report").save_project_blend(
        project.out / project.blend, summary, WORKFLOW_STEP
    )
