"""Build the BIMLoc extension zips (``make extension``): one per platform, every dependency wheel bundled.

Blender (4.2+) installs the wheels an extension lists but resolves nothing itself, so the manifest lists
the full dependency closure of the runtime packages for both Python stacks: CPython 3.11 (Blender
4.2-5.0; ``requirements/extension.txt`` constrained by ``requirements/lock.txt``) and CPython 3.13
(Blender 5.1-5.3; ``extension-313.txt`` / ``lock-313.txt``), so the bundled versions are the tested ones.
bpy is excluded, numpy too because Blender ships it (README "Packaging"). Each closure is resolved by
``pip download --only-binary=:all:`` for that Python on each platform into ``wheels/<platform>/cpXY``
(git-ignored); no cp312 and no free-threaded cp313t wheels are fetched.

Blender installs every listed wheel whose tag fits its Python and, of two versions of one distribution,
the newer. A wheel that fits both Pythons (pure ``py3-none-any`` or stable-ABI ``cp37-abi3``) of a
distribution pinned differently per stack (opencv-python-headless 4.11 vs 4.14) is therefore retagged
to its stack's Python only (``py311-none-any``, ``cp313-cp313-…``; WHEEL and RECORD rewritten), so
Blender 4.2-5.0 never picks the numpy-2 OpenCV.

Steps: download (cached: skipped when ``wheels/<platform>/cpXY/`` is complete) -> retag -> stage a copy of
the source with the ``wheels`` and ``platforms`` lists written into its manifest -> ``blender_ext.py build
--split-platforms`` (the extension tool inside the bpy wheel) -> ``blender_ext.py validate`` each zip.

    python tools/build_extension.py [--out dist] [--platform linux-x64 ...] [--no-wheels] [--only DIST ...]

``--no-wheels`` builds a single zip without bundled wheels for an environment that already has the
packages; ``--only`` bundles just the named distributions (no closure; the install test uses it). The
full build needs network and ~2 GB of downloads.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WHEELS = ROOT / "wheels"
REQ = ROOT / "requirements"
# Python stack -> (runtime requirements, the lock that constrains their closure).
STACKS: dict[str, tuple[Path, Path]] = {
    "3.11": (REQ / "extension.txt", REQ / "lock.txt"),
    "3.13": (REQ / "extension-313.txt", REQ / "lock-313.txt"),
}
# What goes into the extension (everything else in the checkout is development material).
SOURCE_ENTRIES = ("__init__.py", "blender_manifest.toml", "bimloc_addon", "operators", "panels", "projects",
                  "README.md")
# Blender platform name -> pip --platform tags accepted for that platform (newest glibc/macOS last).
PLATFORMS: dict[str, list[str]] = {
    "linux-x64": ["manylinux2014_x86_64"] + [f"manylinux_2_{m}_x86_64" for m in range(17, 36)],
    "windows-x64": ["win_amd64"],
    "macos-arm64": [f"macosx_{v}_0_arm64" for v in range(11, 16)],
}
# Packages Blender itself provides: used from Blender, never bundled (a second copy would clash).
PROVIDED_BY_BLENDER = {"numpy"}
# Development-only pins that are not runtime dependencies of the extension.
NOT_RUNTIME = {"bpy"}


def extension_tool() -> tuple[Path, Path]:
    """(blender_ext.py, tags.py) shipped inside the installed bpy wheel, found without importing bpy."""
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise SystemExit("build_extension: the bpy module is not installed (run `make env`)")
    bpy_dir = Path(spec.origin).parent
    versions = sorted(p for p in bpy_dir.iterdir() if re.fullmatch(r"\d+\.\d+", p.name))
    if not versions:
        raise SystemExit(f"build_extension: no Blender scripts folder under {bpy_dir}")
    scripts = versions[-1] / "scripts"
    return (scripts / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py",
            scripts / "modules" / "_bpy_internal" / "extensions" / "tags.py")


def runtime_requirements(python: str = "3.11") -> list[str]:
    """The pinned runtime packages of one stack (its ``requirements/extension*.txt`` without bpy)."""
    reqs = []
    for line in STACKS[python][0].read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line and _dist_name(line) not in NOT_RUNTIME:
            reqs.append(line)
    return reqs


def _dist_name(requirement_or_wheel: str) -> str:
    name = re.split(r"[=<>!~;\[ ]", requirement_or_wheel, maxsplit=1)[0]
    return re.sub(r"[-_.]+", "-", name).lower()


def _wheel_dist(path: Path) -> str:
    return _dist_name(path.name.split("-")[0])


def download_wheels(platform: str, dest: Path, python: str = "3.11",
                    only: list[str] | None = None) -> list[Path]:
    """The closure of one stack's runtime requirements as wheels for ``platform`` and CPython ``python``,
    cached in ``dest``; with ``only``, just those distributions at their locked versions (no closure)."""
    dest.mkdir(parents=True, exist_ok=True)
    stamp = dest / ".complete.json"
    lock = STACKS[python][1]
    if only:
        pins = {_dist_name(ln): ln.strip() for ln in lock.read_text().splitlines() if "==" in ln}
        reqs, extra = [pins[_dist_name(d)] for d in only], ["--no-deps"]
    else:
        reqs, extra = runtime_requirements(python), []
    key = {"requirements": reqs, "python": python}
    done = json.loads(stamp.read_text()) if stamp.exists() else []
    done = done if isinstance(done, list) else []
    if key in done:
        print(f"wheels for {platform} cp{python}: cached in {dest}", flush=True)
    else:
        abi = "cp" + python.replace(".", "")
        cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "-q",
               "--only-binary=:all:", "--python-version", python, "--implementation", "cp", "--abi", abi,
               "--dest", str(dest), "-c", str(lock), *extra]
        for tag in PLATFORMS[platform]:
            cmd += ["--platform", tag]
        print(f"wheels for {platform} cp{python}: downloading {', '.join(reqs)}", flush=True)
        subprocess.run(cmd + reqs, check=True)
        stamp.write_text(json.dumps(done + [key]) + "\n")
    wanted = {_dist_name(r) for r in reqs} if only else None
    return sorted(p for p in dest.glob("*.whl") if _wheel_dist(p) not in PROVIDED_BY_BLENDER
                  and (wanted is None or _wheel_dist(p) in wanted))


def _fits_both(wheel: Path) -> bool:
    """True for a pure (``py3``/``py2.py3``, ``none``) or stable-ABI (``abi3``) wheel: any CPython 3 fits."""
    py_tag, abi_tag = wheel.name[:-4].split("-")[-3:-1]
    return abi_tag == "abi3" or (abi_tag == "none" and py_tag in ("py3", "py2.py3"))


def retag_for_python(wheel: Path, python: str, dest: Path) -> Path:
    """A copy of ``wheel`` in ``dest`` whose tags admit only CPython ``python`` (``py311-none-any``,
    ``cp313-cp313-<platform>``): filename, ``WHEEL`` tags and ``RECORD`` rewritten, contents unchanged."""
    xy = python.replace(".", "")
    parts = wheel.name[:-4].split("-")
    py_tag, abi_tag, plat = parts[-3:]
    new_py, new_abi = (f"cp{xy}", f"cp{xy}") if abi_tag == "abi3" else (f"py{xy}", abi_tag)
    tags = [f"{new_py}-{new_abi}-{p}" for p in plat.split(".")]
    target = dest / ("-".join(parts[:-3] + [new_py, new_abi, plat]) + ".whl")
    if target.exists() and target.stat().st_mtime >= wheel.stat().st_mtime:
        return target
    dest.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(".tmp")
    with zipfile.ZipFile(wheel) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
        names = zin.namelist()
        wheel_meta = next(n for n in names if n.endswith(".dist-info/WHEEL") and n.count("/") == 1)
        record = wheel_meta[: -len("WHEEL")] + "RECORD"
        lines = [ln for ln in zin.read(wheel_meta).decode().splitlines() if not ln.startswith("Tag:")]
        new_meta = ("\n".join(lines).rstrip("\n") + "\n" + "".join(f"Tag: {t}\n" for t in tags)).encode()
        digest = base64.urlsafe_b64encode(hashlib.sha256(new_meta).digest()).rstrip(b"=").decode()
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == wheel_meta:
                data = new_meta
            elif info.filename == record:
                row = f"{wheel_meta},sha256={digest},{len(new_meta)}"
                rows = [row if r.startswith(wheel_meta + ",") else r for r in data.decode().splitlines()]
                data = ("\n".join(rows) + "\n").encode()
            zout.writestr(info, data)
    tmp.replace(target)
    return target


def stack_wheels(platform: str, only: list[str] | None = None) -> list[Path]:
    """Both stacks' wheels for ``platform``: one copy of each wheel they share, and each wheel of a
    distribution whose version differs between the stacks retagged to its own Python when it would fit
    both (see the module docstring)."""
    per_stack = {py: download_wheels(platform, WHEELS / platform / ("cp" + py.replace(".", "")), py, only)
                 for py in STACKS}
    versions: dict[str, set[str]] = {}
    for wheels in per_stack.values():
        for w in wheels:
            versions.setdefault(_wheel_dist(w), set()).add(w.name.split("-")[1])
    out: dict[str, Path] = {}
    for py, wheels in per_stack.items():
        for w in wheels:
            if len(versions[_wheel_dist(w)]) > 1 and _fits_both(w):
                w = retag_for_python(w, py, WHEELS / platform / "retagged")
            out.setdefault(w.name, w)
    return sorted(out.values(), key=lambda p: p.name)


def stage_source(stage: Path, wheels: list[Path], platforms: list[str]) -> Path:
    """A copy of the extension source at ``stage/bimloc`` whose manifest lists ``wheels``/``platforms``.

    Wheels are hard-linked into ``stage/bimloc/wheels`` (copied when linking is not possible).
    """
    src = stage / "bimloc"
    if stage.exists():
        shutil.rmtree(stage)
    src.mkdir(parents=True)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.blend1")
    for entry in SOURCE_ENTRIES:
        path = ROOT / entry
        if path.is_dir():
            shutil.copytree(path, src / entry, ignore=ignore)
        elif path.exists():
            shutil.copy2(path, src / entry)
    if wheels:
        (src / "wheels").mkdir()
        for whl in wheels:
            target = src / "wheels" / whl.name
            if target.exists():
                continue
            try:
                os.link(whl, target)
            except OSError:
                shutil.copy2(whl, target)
    manifest = src / "blender_manifest.toml"
    names = sorted({w.name for w in wheels})
    manifest.write_text(with_manifest_lists(manifest.read_text(), names, platforms))
    # The staged manifest must still parse and carry what we wrote.
    data = tomllib.loads(manifest.read_text())
    assert len(data["wheels"]) == len({w.name for w in wheels}), "staged manifest lost wheels"
    return src


def with_manifest_lists(text: str, wheel_names: list[str], platforms: list[str]) -> str:
    """The manifest text with its ``wheels = [...]`` replaced and ``platforms = [...]`` set."""
    wheels_toml = "wheels = [\n" + "".join(f'  "./wheels/{n}",\n' for n in wheel_names) + "]"
    text, n = re.subn(r"(?ms)^wheels\s*=\s*\[.*?\]", lambda _m: wheels_toml, text, count=1)
    if n != 1:
        raise SystemExit("build_extension: blender_manifest.toml has no top-level `wheels = [...]` line")
    platforms_toml = "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]"
    text, n = re.subn(r"(?m)^platforms\s*=\s*\[.*?\]", lambda _m: platforms_toml, text, count=1)
    if n == 0:
        text = text.replace(wheels_toml, wheels_toml + "\n" + platforms_toml, 1)
    return text


def run_tool(*args: str) -> str:
    tool, _tags = extension_tool()
    proc = subprocess.run([sys.executable, str(tool), *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"build_extension: blender_ext {args[0]} failed:\n{proc.stdout}{proc.stderr}")
    return proc.stdout


def build(out: Path, platforms: list[str], bundle_wheels: bool = True, only: list[str] | None = None
          ) -> list[Path]:
    """Build (and validate) the zips into ``out``; returns their paths. ``only``: bundle just these
    distributions (both stacks' wheels of each) instead of the whole closure."""
    _tool, tags = extension_tool()
    out.mkdir(parents=True, exist_ok=True)
    wheels: list[Path] = []
    if bundle_wheels:
        for platform in platforms:
            wheels += stack_wheels(platform, only)
    stage = out / "stage"
    src = stage_source(stage, wheels, platforms)
    before = set(out.glob("*.zip"))
    for old in before:
        old.unlink()
    args = ["build", "--source-dir", str(src), "--output-dir", str(out), "--valid-tags", str(tags)]
    if bundle_wheels and len(platforms) > 1:
        args.append("--split-platforms")
    print(run_tool(*args).strip(), flush=True)
    zips = sorted(out.glob("*.zip"))
    for z in zips:
        run_tool("validate", str(z))
        print(f"valid: {z} ({z.stat().st_size / 1e6:.1f} MB)", flush=True)
    shutil.rmtree(stage)
    return zips


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=ROOT / "dist", help="output folder (default: dist/)")
    p.add_argument("--platform", action="append", choices=sorted(PLATFORMS),
                   help="build only these platforms (repeatable; default: all three)")
    p.add_argument("--no-wheels", action="store_true",
                   help="bundle no wheels (for a Blender/bpy that already has the packages)")
    p.add_argument("--only", action="append", metavar="DIST",
                   help="bundle only these distributions' wheels, both stacks (repeatable; no closure)")
    args = p.parse_args(argv)
    platforms = args.platform or list(PLATFORMS)
    build(args.out, platforms, bundle_wheels=not args.no_wheels, only=args.only)
    return 0


if __name__ == "__main__":
    sys.exit(main())
