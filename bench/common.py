"""Benchmark helpers: the machine description and writing a section of BENCHMARKS.md plus JSON.

Each benchmark owns one section of BENCHMARKS.md between ``<!-- bench:NAME -->`` markers and writes its
raw figures to ``bench/results/NAME.json``; re-running replaces only that section.
"""

from __future__ import annotations

import json
import os
import platform
import re
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS = ROOT / "BENCHMARKS.md"
RESULTS = ROOT / "bench" / "results"


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    system = f"{platform.system()} {platform.release()}"
    return f"{cpu}, {os.cpu_count()} cores, {system}, Python {platform.python_version()}"


def write_section(name: str, title: str, markdown: str, data: dict) -> None:
    """Replace (or append) the section ``name`` of BENCHMARKS.md and write its JSON."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    data = {"name": name, "machine": machine(), "date": stamp, **data}
    (RESULTS / f"{name}.json").write_text(json.dumps(data, indent=1, default=str) + "\n")
    body = (f"<!-- bench:{name} -->\n## {title}\n\n_Machine: {data['machine']}; run {stamp}; "
            f"`python -m bench {name}`._\n\n{markdown.strip()}\n<!-- /bench:{name} -->")
    header = "# BIMLoc benchmarks\n\nWritten by `make bench`.\n"
    text = BENCHMARKS.read_text() if BENCHMARKS.exists() else header
    pattern = re.compile(rf"<!-- bench:{re.escape(name)} -->.*?<!-- /bench:{re.escape(name)} -->", re.S)
    text = pattern.sub(lambda _: body, text) if pattern.search(text) else text.rstrip() + "\n\n" + body + "\n"
    BENCHMARKS.write_text(text)


def timed(fn, *args, repeat: int = 5, **kwargs):
    """Median wall time (s) over ``repeat`` runs and the last result."""
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn(*args, **kwargs)
        times.append(time.perf_counter() - t0)
    times.sort()
    return times[len(times) // 2], result
