"""``python -m bench synth``: wall and CPU time of ``synth`` for every preset, as the CLI runs it.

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


if __name__ == "__main__":
    main()
