"""The extension zip builds, validates, installs into bpy's user repository and works from the installed copy.

The test builds the Linux zip with the cp311 AND cp313 wheels of two small dependencies only (this
environment already has the packages; the full three-platform build with ~2 GB of wheels is
`make extension`): markupsafe (a compiled wheel per Python) and platformdirs (pure, pinned differently
in the two locks, so it is retagged per Python). `make test` runs this file on bpy 5.0 (stack 3.11), 5.3
(stack 3.13), 4.2 LTS and 5.2: each Blender must unpack exactly its own Python's wheels. The install runs
in a fresh Python process with its own Blender user folder so this session's dev copy is not disturbed.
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
    from pathlib import Path
    import bpy
    zip_path, k_path = sys.argv[1], sys.argv[2]
    res = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                   enable_on_install=True)
    mod = sys.modules["bl_ext.user_default.bimloc"]
    out = {"install": sorted(res), "module_file": mod.__file__,
           "ops": sorted(dir(bpy.ops.bimloc))}
    out["add_camera"] = sorted(bpy.ops.bimloc.add_camera(intrinsics_path=k_path, location=(1.0, 2.0, 3.0)))
    cam = bpy.context.scene.camera
    local = Path(bpy.utils.user_resource("EXTENSIONS", path=".local"))
    site = sorted(local.glob("lib/python*/site-packages"))
    out["site_packages"] = {str(p): sorted(q.name for q in p.iterdir()) for p in site}
    out["camera"] = [cam.name, list(cam.matrix_world.translation), bpy.context.scene.render.resolution_x]
    out["deps"] = importlib.import_module(mod.__name__ + ".bimloc_addon.deps").problems()
    print("RESULT " + json.dumps(out))
""")


BUNDLED = ["markupsafe", "platformdirs"]  # small: one compiled per Python, one pure pinned per stack


def _locked(dist: str, python: str) -> str:
    lock = build_extension.STACKS[python][1].read_text()
    return next(ln.split("==")[1].strip() for ln in lock.splitlines() if ln.startswith(dist + "=="))


@pytest.fixture(scope="module")
def linux_zip(tmp_path_factory):
    out = tmp_path_factory.mktemp("dist")
    zips = build_extension.build(out, ["linux-x64"], bundle_wheels=True, only=BUNDLED)
    assert len(zips) == 1
    return zips[0]


def test_zip_contents(linux_zip):
    with zipfile.ZipFile(linux_zip) as zf:
        names = set(zf.namelist())
        manifest = tomllib.loads(zf.read("blender_manifest.toml").decode())
    assert {"__init__.py", "blender_manifest.toml", "operators/convert.py", "bimloc_addon/deps.py"} <= names
    assert not any(n.startswith(("tests/", "bench/", ".venv/")) for n in names)
    assert all(n.endswith(".whl") for n in names if n.startswith("wheels/"))
    assert manifest["id"] == "bimloc" and manifest["platforms"] == ["linux-x64"]
    assert set(manifest["permissions"]) >= {"files", "camera"}
    assert "blender_version_max" not in manifest  # Blender 5.1-5.3 (and later) may install it
    wheels = sorted(n.split("/")[-1] for n in names if n.endswith(".whl"))
    assert sorted(manifest["wheels"]) == sorted(f"./wheels/{w}" for w in wheels)
    ms = _locked("markupsafe", "3.11")
    assert [w.split("-")[2] for w in wheels if w.startswith(f"markupsafe-{ms}-")] == ["cp311", "cp313"]
    # platformdirs differs between the locks: each pure wheel is narrowed to its own Python
    assert f"platformdirs-{_locked('platformdirs', '3.11')}-py311-none-any.whl" in wheels
    assert f"platformdirs-{_locked('platformdirs', '3.13')}-py313-none-any.whl" in wheels
    assert not any(t in w for w in wheels for t in ("cp312", "cp313t", "numpy"))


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
    # Blender unpacked exactly this Python's wheels: the cp3XY markupsafe and this stack's platformdirs.
    python = f"{sys.version_info[0]}.{sys.version_info[1]}"
    (site, entries), = res["site_packages"].items()
    assert site.endswith(f"python{python}/site-packages")
    assert f"markupsafe-{_locked('markupsafe', python)}.dist-info" in entries
    assert [e for e in entries if e.startswith("platformdirs-")] == [
        f"platformdirs-{_locked('platformdirs', python)}.dist-info"]
    speedups = list(Path(site, "markupsafe").glob("_speedups.*.so"))
    assert [p.name.split(".")[1] for p in speedups] == [f"cpython-{python.replace('.', '')}-x86_64-linux-gnu"]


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
