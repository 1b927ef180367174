"""bpy and open3d load in either order in the module form (bpy 5.1+ and open3d ship clashing TBB copies).

Each case runs in a fresh interpreter: the engine raycasts with open3d and the add-on, enabled in bpy, runs
an operator. The control case imports open3d then bpy with no BIMLoc in between: on stack 3.13 (bpy 5.3)
that fails on a TBB symbol, so there BIMLoc's error for that order must name the fix; where the control
works (bpy 5.0), that order must work too.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = [pytest.mark.blender, pytest.mark.slow]

ROOT = Path(__file__).resolve().parent.parent

WORK = textwrap.dedent("""
    def engine_work():
        from bimloc_addon.meshes import box_mesh
        from bimloc_addon.render.raycast import MeshScene
        import numpy as np
        v, f = box_mesh([-1, -1, -1], [1, 1, 1])
        t, _ = MeshScene(v, f).cast(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]))[:2]
        return float(np.asarray(t).reshape(-1)[0])

    def addon_work():
        import os
        from bimloc_addon.blender_bridge import blender_layer
        from bimloc_addon.camera import Intrinsics
        from bimloc_addon.formats.intrinsics import write_intrinsics
        import bpy
        blender_layer()
        k = os.path.abspath("k.json")
        write_intrinsics(k, Intrinsics(800, 600, 650, 650, 400, 300))
        res = bpy.ops.bimloc.add_camera(intrinsics_path=k, location=(1.0, 2.0, 3.0))
        return [sorted(res), list(bpy.context.scene.camera.matrix_world.translation)]
""")

CASES = {
    "bpy_first": "import bpy\nimport open3d\n",
    "open3d_first_engine_first": "import bimloc_addon\nimport open3d\n",
    "engine_open3d_module_first": "import bimloc_addon.render.raycast\nimport open3d\n",
}


def _run(code: str, tmp_path) -> subprocess.CompletedProcess:
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender-user"), PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          cwd=tmp_path, timeout=300)


@pytest.mark.parametrize("case", sorted(CASES))
def test_engine_and_addon_work_in_either_order(case, tmp_path):
    code = CASES[case] + WORK + "import json\nprint('RESULT', json.dumps([engine_work(), addon_work()]))\n"
    proc = _run(code, tmp_path)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stderr[-3000:]
    hit_distance, (op_result, camera_location) = json.loads(lines[-1][len("RESULT "):])
    assert hit_distance == pytest.approx(1.0, abs=1e-5)  # the ray from the centre hits the face at x = 1
    assert op_result == ["FINISHED"] and camera_location == pytest.approx([1.0, 2.0, 3.0])


def test_wrong_order_in_a_users_script_names_the_fix(tmp_path):
    control = _run("import open3d\nimport bpy\nprint('CONTROL ok')\n", tmp_path)
    clash = "undefined symbol" in control.stderr and "tbb" in control.stderr
    assert clash or "CONTROL ok" in control.stdout, control.stderr[-2000:]
    code = textwrap.dedent("""
        import open3d
        from bimloc_addon.blender_bridge import blender_layer
        from bimloc_addon.errors import BimlocError
        try:
            blender_layer()
            print("RESULT ok")
        except BimlocError as exc:
            print("RESULT error", exc)
    """)
    proc = _run(code, tmp_path)
    result = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and result, proc.stderr[-3000:]
    if clash:  # stack 3.13: bpy cannot load after open3d; the message says what to change
        assert result[-1].startswith("RESULT error")
        assert "import bpy (or bimloc_addon) before open3d" in result[-1]
    else:
        assert result[-1] == "RESULT ok"
