"""Batch projects: parsing errors name the field, re-runs skip fresh steps, the CLI runs a project."""

import json
import os
import textwrap
from pathlib import Path

import pytest

from bimloc_addon.cli import main
from bimloc_addon.errors import InputError
from bimloc_addon.project import load_project, run_project

ROOT = Path(__file__).resolve().parent.parent

TWO_STEPS = """
[project]
name = "cams"
out = "out"
report = false

[[step]]
run = "camera-info"
width = 640
height = 480
hfov-deg = {hfov}
out = "K.json"

[[step]]
run = "camera-info"
file = "{{out}}/K.json"
out = "K2.json"
"""


def _write(tmp_path, text, name="p.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "[project]\nname = 3\n[[step]]\nrun = 'camera-info'\nout = 'k.json'",
            "project.name = 3: expected a string",
        ),
        (
            "[project]\nouts = 'x'\n[[step]]\nrun = 'camera-info'\nout = 'k.json'",
            "project.outs: unknown field",
        ),
        ("[projekt]\n", "unknown table 'projekt'"),
        ("[project]\nname = 'x'\n", "no steps"),
        ("[[step]]\nrun = 'synt'\n", "step[1].run = 'synt': expected one of"),
        (
            "[[step]]\nrun = 'camera-info'\nout = 'k.json'\nwidht = 640",
            "step[1].widht: unknown option of 'camera-info'",
        ),
        (
            "[[step]]\nrun = 'camera-info'\nout = 'k.json'\nwidth = '640'",
            "step[1].width = '640': expected an integer",
        ),
        ("[[step]]\nrun = 'camera-info'\nout = 'k.json'\nhfov_deg = 'wide'", "expected a number"),
        ("[[step]]\nrun = 'camera-info'\nout = 'k.json'\nrealsense-d435i = 1", "expected true or false"),
        (
            "[[step]]\nrun = 'synth'\npreset = 'tunnel'\nout = 's'",
            "step[1].preset = 'tunnel': expected one of",
        ),
        ("[[step]]\nrun = 'synth'\nout = 's'", "'synth' needs preset"),
        ("[[step]]\nrun = 'camera-info'\nout = ['a']", "step[1].out = ['a']: expected a string"),
        ("[[step]\n", "not valid TOML"),
    ],
)
def test_bad_fields_are_named(tmp_path, text, message):
    path = _write(tmp_path, text)
    with pytest.raises(InputError) as info:
        load_project(path)
    assert message in str(info.value) and str(path) in str(info.value)


def test_cli_reports_bad_field_in_one_line(tmp_path, capsys):
    path = _write(tmp_path, "[[step]]\nrun = 'camera-info'\nout = 'k.json'\nwidht = 640")
    assert main(["run", str(path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "step[1].widht" in err[0]


def test_rerun_skips_fresh_steps(tmp_path):
    path = _write(tmp_path, TWO_STEPS.format(hfov=60.0))
    first = run_project(path)
    assert [s["status"] for s in first["steps"]] == ["ran", "ran"]
    out = tmp_path / "out"
    k = json.loads((out / "K.json").read_text())
    assert k["width"] == 640 and k["fx"] == pytest.approx(320 / 0.5773502691896258, rel=1e-9)
    assert (out / "logs" / "01-camera-info.log").read_text().startswith("$ bimloc camera-info")
    assert run_project(path)["steps"][0]["status"] == "skipped"
    assert [s["status"] for s in json.loads((out / "PROJECT.json").read_text())["steps"]] == ["skipped"] * 2
    # The second step's input changes on disk: only it runs again.
    os.utime(out / "K.json", (os.path.getmtime(out / "K2.json") + 5,) * 2)
    assert [s["status"] for s in run_project(path)["steps"]] == ["skipped", "ran"]
    # An option of the first step changes: it runs, and its newer output makes the second run too.
    _write(tmp_path, TWO_STEPS.format(hfov=70.0))
    assert [s["status"] for s in run_project(path)["steps"]] == ["ran", "ran"]
    assert json.loads((out / "K2.json").read_text())["fx"] == pytest.approx(
        320 / 0.7002075382097097, rel=1e-9
    )
    # A deleted output makes its step run; --force runs everything.
    (out / "K2.json").unlink()
    assert [s["status"] for s in run_project(path)["steps"]] == ["skipped", "ran"]
    assert [s["status"] for s in run_project(path, force=True)["steps"]] == ["ran", "ran"]


def test_failed_step_is_recorded_and_reported(tmp_path):
    path = _write(
        tmp_path,
        """
        [project]
        out = "o"
        report = false
        [[step]]
        run = "camera-info"
        file = "missing.json"
        out = "K.json"
    """,
    )
    with pytest.raises(InputError, match="missing.json"):
        run_project(path)
    summary = json.loads((tmp_path / "o" / "PROJECT.json").read_text())
    assert summary["steps"][0]["status"] == "failed" and "missing.json" in summary["steps"][0]["error"]


def test_cli_run_writes_report(tmp_path, capsys):
    path = _write(tmp_path, TWO_STEPS.format(hfov=60.0).replace("report = false", "report = true"))
    assert main(["run", str(path)]) == 0
    report = tmp_path / "out" / "report" / "report.html"
    assert 'id="plot-time_per_stage"' in report.read_text()
    assert "01-camera-info" in capsys.readouterr().out


def test_shipped_projects_parse():
    for path in sorted((ROOT / "projects").glob("*.toml")):
        project = load_project(path)
        assert project.steps, path
