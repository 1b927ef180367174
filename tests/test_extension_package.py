"""The extension zip builds, validates, installs into bpy's user repository and works from the installed copy.

The test builds the Linux zip WITHOUT bundled wheels (this environment already has the packages; the full
three-platform build with ~1 GB of wheels is `make extension`). The install runs in a fresh Python
process with its own Blender user folder so this session's dev copy of the add-on is not disturbed.
"""

import json
import os
import subprocess
import sys
import textwrap
import tomllib
import zipfile
from pathlib import Path

import pytest

pytestmark = [pytest.mark.blender, pytest.mark.slow]

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
import build_extension  # noqa: E402

INSTALL_SCRIPT = textwrap.dedent("""
    import importlib, json, sys
    import bpy
    zip_path, k_path = sys.argv[1], sys.argv[2]
    res = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                   enable_on_install=True)
    mod = sys.modules["bl_ext.user_default.bimloc"]
    out = {"install": sorted(res), "module_file": mod.__file__,
           "ops": sorted(dir(bpy.ops.bimloc))}
    out["add_camera"] = sorted(bpy.ops.bimloc.add_camera(intrinsics_path=k_path, location=(1.0, 2.0, 3.0)))
    cam = bpy.context.scene.camera
    out["camera"] = [cam.name, list(cam.matrix_world.translation), bpy.context.scene.render.resolution_x]
    out["deps"] = importlib.import_module(mod.__name__ + ".bimloc_addon.deps").problems()
    print("RESULT " + json.dumps(out))
""")


@pytest.fixture(scope="module")
def linux_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    zips = build_extension.build(out, ["linux-x64"], bundle_wheels=False)
    assert len(zips) == 1
    return zips[0]


def test_zip_contents(linux_zip):
    with zipfile.ZipFile(linux_zip) as zf:
        names = set(zf.namelist())
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    assert {"__init__.py", "blender_manifest.toml", "operators/convert.py", "bimloc_addon/deps.py"} <= names
    assert not any(n.startswith(("tests/", "bench/", ".venv/", "wheels/")) for n in names)
    assert manifest["id"] == "bimloc" and manifest["platforms"] == ["linux-x64"]
    assert set(manifest["permissions"]) >= {"files", "camera"}


def test_manifest_lists_written_into_stage(tmp_path):
    text = (ROOT / "blender_manifest.toml").read_text()
    staged = tomllib.loads(build_extension.with_manifest_lists(text, ["a-1-py3-none-any.whl"], ["linux-x64"]))
    assert staged["wheels"] == ["./wheels/a-1-py3-none-any.whl"] and staged["platforms"] == ["linux-x64"]


def test_install_and_run_operator_from_installed_copy(linux_zip, tmp_path):
    from bimloc_addon.camera import Intrinsics
    from bimloc_addon.formats.intrinsics import write_intrinsics

    k_path = tmp_path / "k.json"
    write_intrinsics(k_path, Intrinsics(800, 600, 650, 650, 400, 300))
    script = tmp_path / "install.py"
    script.write_text(INSTALL_SCRIPT)
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender-user"))
    proc = subprocess.run([sys.executable, str(script), str(linux_zip), str(k_path)], env=env,
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout[-3000:] + proc.stderr[-3000:]
    res = json.loads(lines[-1][len("RESULT "):])
    assert res["install"] == ["FINISHED"]
    # The module runs from the installed copy inside the temporary user folder, not from this checkout.
    assert str(tmp_path / "blender-user") in res["module_file"]
    assert "add_camera" in res["ops"] and res["add_camera"] == ["FINISHED"]
    assert res["camera"][1] == pytest.approx([1.0, 2.0, 3.0]) and res["camera"][2] == 800
    assert res["deps"] == []


def test_dependency_check_messages():
    from bimloc_addon import deps

    assert deps.problems() == []  # this environment has every runtime package
    assert "sudo apt-get install libusb-1.0-0" in deps._missing_library_hint(
        ImportError("libusb-1.0.so.0: cannot open shared object file"))
    old = deps.Dependency("cv2", "opencv-python-headless", (99,), None, "test")
    status = deps._check(old)
    assert not status.ok and "too old" in status.message and "opencv-python-headless >= 99" in status.message
    missing = deps._check(deps.Dependency("no_such_module_x", "no-such-dist", (1,), None, "test"))
    assert not missing.ok and "pip install no-such-dist" in missing.message
