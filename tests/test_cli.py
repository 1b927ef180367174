"""The batch entry point, in both forms: ``python -m bimloc_addon`` and ``batch.py -- …`` under bpy."""

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def run_cli(*args, batch: str | None = None):
    """``python -m bimloc_addon …``, or with ``batch`` (an interpreter with bpy) ``batch.py -- …``."""
    cmd = [batch, str(ROOT / "bimloc_addon" / "batch.py"), "--", *args] if batch else \
        [sys.executable, "-m", "bimloc_addon", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_help_lists_commands():
    out = run_cli("--help")
    assert out.returncode == 0
    for name in ("synth", "demo", "camera-info"):
        assert name in out.stdout


def test_unknown_command_and_bad_input_are_one_clear_line(tmp_path):
    out = run_cli("frobnicate")
    assert out.returncode == 2 and "unknown command 'frobnicate'" in out.stderr
    bad = tmp_path / "k.json"
    bad.write_text('{"width": 640, "height": 480}')
    out = run_cli("camera-info", str(bad))
    assert out.returncode == 1
    assert "Traceback" not in out.stderr and "k.json" in out.stderr and "fx, fy, cx, cy" in out.stderr


def test_batch_form_runs_in_bpy_with_same_arguments(tmp_path, blender_python):
    args = ("camera-info", "--width", "1920", "--height", "1080", "--hfov-deg", "47",
            "--out", str(tmp_path / "k.json"))
    plain, batch = run_cli(*args), run_cli(*args, batch=blender_python)
    assert plain.returncode == 0 and batch.returncode == 0, batch.stderr
    # bpy 5.3 logs a colour-management line to stdout when it loads: the JSON starts at the first "{" line
    out = batch.stdout
    batch_json = out if out.startswith("{") else out[out.index("\n{") + 1:]
    assert json.loads(plain.stdout)["fx"] == json.loads(batch_json)["fx"]
    assert json.loads((tmp_path / "k.json").read_text())["width"] == 1920
