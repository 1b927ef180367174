"""The ``blender`` marker comes from tests/conftest.py's collection hook: ``-m "not blender"`` (``make
test-fast``) collects without bpy and leaves out every test that needs it, also through the synth fixtures."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# Tests that need bpy without a marker of their own: through a fixture, a subprocess or a module fixture.
NEED_BPY = [
    "tests/test_cli.py::test_batch_form_runs_in_bpy_with_same_arguments",  # blender_python
    # through its module fixture on synth_corridor_small
    "tests/test_lidar_synth.py::test_synth_corridor_accuracy_moved_column_and_clutter",
]


def _collect(*args: str, bpy_dir: Path) -> set[str]:
    cmd = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", *args]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "PYTHONPATH": str(bpy_dir)})
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    return set(out.stdout.split())


def test_not_blender_collects_without_bpy_and_leaves_out_bpy_tests(tmp_path):
    (tmp_path / "bpy.py").write_text("raise ImportError('bpy is blocked in this check')\n")
    collected = _collect("-m", "not blender", bpy_dir=tmp_path)
    assert "tests/test_cli.py::test_help_lists_commands" in collected
    assert not collected & set(NEED_BPY)
    # ... and the LTS run's -m blender has them
    assert set(NEED_BPY) <= _collect("-m", "blender", *{n.split("::")[0] for n in NEED_BPY}, bpy_dir=tmp_path)
