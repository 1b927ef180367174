"""Build the BIMLoc extension zips (``make extension``): one per platform, every dependency wheel bundled.

Blender (4.2+) installs the wheels an extension lists but resolves nothing itself, so the manifest lists
the full dependency closure of the runtime packages in ``requirements/extension.txt`` (bpy excluded;
numpy excluded because Blender ships it — see README "Packaging"). The closure is resolved by
``pip download --only-binary=:all:`` for CPython 3.11 on each platform, constrained by
``requirements/lock.txt`` so the bundled versions are the tested ones, into ``wheels/`` (git-ignored).

Steps: download (cached: skipped when ``wheels/<platform>/`` is complete) -> stage a copy of the source
with the ``wheels`` and ``platforms`` lists written into its manifest -> ``blender_ext.py build
--split-platforms`` (the extension tool inside the bpy wheel) -> ``blender_ext.py validate`` each zip.

    python tools/build_extension.py [--out dist] [--platform linux-x64 ...] [--no-wheels]

``--no-wheels`` builds a single zip without bundled wheels for an environment that already has the
packages (the test suite uses it; the full build needs network and ~1 GB of downloads).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
WHEELS = ROOT / "wheels"
REQUIREMENTS = ROOT / "requirements" / "extension.txt"
LOCK = ROOT / "requirements" / "lock.txt"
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


def runtime_requirements() -> list[str]:
    """The pinned runtime packages (``requirements/extension.txt`` without bpy)."""
    reqs = []
    for line in REQUIREMENTS.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line and _dist_name(line) not in NOT_RUNTIME:
            reqs.append(line)
    return reqs


def _dist_name(requirement_or_wheel: str) -> str:
    name = re.split(r"[=<>!~;\[ -]", requirement_or_wheel, maxsplit=1)[0]
    return re.sub(r"[-_.]+", "-", name).lower()


def _wheel_dist(path: Path) -> str:
    return _dist_name(path.name.split("-")[0])


def download_wheels(platform: str, dest: Path) -> list[Path]:
    """The closure of the runtime requirements as cp311 wheels for ``platform``, cached in ``dest``."""
    dest.mkdir(parents=True, exist_ok=True)
    stamp = dest / ".complete.json"
    reqs = runtime_requirements()
    if stamp.exists() and json.loads(stamp.read_text()).get("requirements") == reqs:
        print(f"wheels for {platform}: cached in {dest}", flush=True)
    else:
        cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "-q",
               "--only-binary=:all:", "--python-version", "3.11", "--implementation", "cp", "--abi", "cp311",
               "--dest", str(dest), "-c", str(LOCK)]
        for tag in PLATFORMS[platform]:
            cmd += ["--platform", tag]
        print(f"wheels for {platform}: downloading the closure of {', '.join(reqs)}", flush=True)
        subprocess.run(cmd + reqs, check=True)
        stamp.write_text(json.dumps({"requirements": reqs}) + "\n")
    return sorted(p for p in dest.glob("*.whl") if _wheel_dist(p) not in PROVIDED_BY_BLENDER)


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


def build(out: Path, platforms: list[str], bundle_wheels: bool = True) -> list[Path]:
    """Build (and validate) the zips into ``out``; returns their paths."""
    _tool, tags = extension_tool()
    out.mkdir(parents=True, exist_ok=True)
    wheels: list[Path] = []
    if bundle_wheels:
        for platform in platforms:
            wheels += download_wheels(platform, WHEELS / platform)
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
    args = p.parse_args(argv)
    platforms = args.platform or list(PLATFORMS)
    build(args.out, platforms, bundle_wheels=not args.no_wheels)
    return 0


if __name__ == "__main__":
    sys.exit(main())
