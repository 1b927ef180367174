"""``python -m bench synth``: wall and CPU time of ``synth`` for every preset, as the CLI runs it, and
of ``synth --preset walk`` through each dev IFC (``walk()``, its own section: ``python -m bench synth_walk``).

Each run is a fresh process (``python -m bimloc_addon synth …``), so Blender start-up is included. The
load average is recorded: on a shared machine wall time grows with it while CPU time does not.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import ROOT, write_section

RUNS = [
    ("corridor", False),
    ("cctv", False),
    ("large", False),
    ("corridor", True),
    ("cctv", True),
    ("large", True),
]


def _cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main():
    rows, data = [], {"runs": []}
    with tempfile.TemporaryDirectory(prefix="bench-synth-") as tmp:
        for preset, small in RUNS:
            out = Path(tmp) / f"{preset}{'_small' if small else ''}"
            cmd = [
                sys.executable,
                "-m",
                "bimloc_addon",
                "synth",
                "--preset",
                preset,
                "--seed",
                "0",
                "--out",
                str(out),
            ] + (["--small"] if small else [])
            load0, cpu0, t0 = os.getloadavg()[0], _cpu_children(), time.perf_counter()
            done = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
            wall, cpu = time.perf_counter() - t0, _cpu_children() - cpu0
            load = (load0 + os.getloadavg()[0]) / 2
            m = json.loads((out / "manifest.json").read_text())
            size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
            if preset == "corridor":
                what = f"{m['camera']['n_keyframes']} keyframes 640x480, {m['lidar']['n_scans']} scans"
            elif preset == "cctv":
                w, h = m["camera"]["intrinsics"]["width"], m["camera"]["intrinsics"]["height"]
                what = f"{m['frames']['n_frames']} frames {w}x{h}, {len(m['objects'])} objects"
            else:
                what = f"{m['model']['n_products']} products"
            run = {
                "preset": preset,
                "small": small,
                "wall_s": wall,
                "cpu_s": cpu,
                "load_avg": load,
                "files": len(m["files"]),
                "bytes": size,
                "content": what,
            }
            data["runs"].append(run)
            rows.append(
                f"| `{preset}{' --small' if small else ''}` | {what} | {wall:.1f} | {cpu:.1f} | {load:.1f} "
                f"| {len(m['files'])} | {size / 1e6:.1f} |"
            )
            print(rows[-1], flush=True)
    table = (
        "Target: `corridor` and `cctv` each under 2 minutes on 2 cores (wall time, one fresh process each, "
        "Blender start-up and Workbench rendering included).\n\n"
        "| command | content | wall s | CPU s | load avg | files | MB |\n|---|---|---|---|---|---|---|\n"
        + "\n".join(rows)
    )
    write_section("synth", "Synthetic scenes (`synth`)", table, data)


WALK_MODELS = ["SmallModelIfc2x3", "IfcOpenHouse_IFC4", "AC20-FZK-Haus", "duplex", "House"]
WALK_RUNS = [(m, "workbench") for m in WALK_MODELS] + [("SmallModelIfc2x3", "cycles")]


def walk():
    """``synth --preset walk --small`` per dev IFC (fresh process each; Blender start-up included), and
    the model's load (triangulation) time in this process."""
    from bimloc_addon.bim.model import load_model

    data_dir = ROOT.parent / "shared" / "data" / "ifc"
    if not data_dir.is_dir():
        print(f"bench synth walk: {data_dir} not found, skipped")
        return
    rows, data = [], {"runs": []}
    with tempfile.TemporaryDirectory(prefix="bench-walk-") as tmp:
        for name, engine in WALK_RUNS:
            ifc = data_dir / f"{name}.ifc"
            c0, t0 = time.process_time(), time.perf_counter()
            load_model(ifc, exclude_classes=("IfcOpeningElement",))
            load_wall, load_cpu = time.perf_counter() - t0, time.process_time() - c0
            out = Path(tmp) / f"{name}_{engine}"
            cmd = [sys.executable, "-m", "bimloc_addon", "synth", "--preset", "walk", "--model", str(ifc),
                   "--seed", "0", "--small", "--engine", engine, "--as-built",
                   "moved-wall,furniture,people,ceiling", "--out", str(out)]  # fmt: skip
            load0, cpu0, t0 = os.getloadavg()[0], _cpu_children(), time.perf_counter()
            done = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            if done.returncode != 0:
                raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
            wall, cpu = time.perf_counter() - t0, _cpu_children() - cpu0
            load = (load0 + os.getloadavg()[0]) / 2
            m = json.loads((out / "manifest.json").read_text())
            run = {"model": name, "engine": engine, "wall_s": wall, "cpu_s": cpu, "load_avg": load,
                   "model_load_wall_s": load_wall, "model_load_cpu_s": load_cpu,
                   "triangles": m["model"]["triangles"], "storey": m["storey"]["name"],
                   "route_m": m["route"]["length_m"], "keyframes": m["camera"]["n_keyframes"],
                   "degenerate": len(m["degenerate_frames"]), "scans": m["lidar"]["n_scans"]}  # fmt: skip
            data["runs"].append(run)
            rows.append(
                f"| {name} | {engine} | {run['triangles']} | {run['storey']} | {run['route_m']:.1f} | "
                f"{run['keyframes']} ({run['degenerate']}) | {run['scans']} | {wall:.1f} | {cpu:.1f} | "
                f"{load_cpu:.1f} | {load:.1f} |"
            )
            print(rows[-1], flush=True)
    table = (
        "`synth --preset walk --model M --small --as-built moved-wall,furniture,people,ceiling` (320x240 "
        "keyframes, 30 VLP-16 scans), one fresh process each. Target: a `--small` walk of a small model "
        "under 30 s. CPU s is the child process's CPU time (judge by it: wall time grows with the shared "
        "machine's load); 'load CPU s' is the model's triangulation alone, in the bench process.\n\n"
        "| model | engine | triangles | storey | route m | keyframes (degenerate) | scans | wall s | CPU s "
        "| load CPU s | load avg |\n|---|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows)
    )
    write_section("synth_walk", "Walks through the dev IFCs (`synth --preset walk --small`)", table, data)


if __name__ == "__main__":
    main()
