"""``make fuzz``: the long fuzz of every reader (tests/fuzz_targets.py), crash-safe.

Each target runs in its own worker process for its share of the time (default 10 minutes in all). The
worker writes every case to ``current`` before reading it, under a 4 GiB address-space limit; a case that
raises anything but a BimlocError, kills the worker (segfault, out of memory) or stalls it for 60 s is
copied to tests/fuzz_corpus/<target>/ (which the suite replays) and the worker restarts. Prints one line
per target and a JSON summary; exit 1 when anything was found.

Usage: .venv/bin/python tools/fuzz.py [--minutes 10] [--only NAME] [--corpus DIR]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
STALL_S = 60.0


def worker(name: str, seconds: float, folder: Path) -> int:
    """Fuzz one target until ``seconds`` pass; appends 'ok'/'error'/'crash' counts to folder/counts.json
    and writes each crashing case (Python exceptions) to folder/found/."""
    import resource

    from hypothesis.errors import NonInteractiveExampleWarning

    from tests.fuzz_targets import BY_NAME, inputs, run_target

    resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
    warnings.simplefilter("ignore", NonInteractiveExampleWarning)
    target = BY_NAME[name]
    seed_dir = folder / "seed"
    seed_dir.mkdir(exist_ok=True)
    seed = target.seed(seed_dir)
    strategy = inputs(seed)
    current = folder / f"current{target.suffix}"
    counts = {"ok": 0, "error": 0, "crash": 0}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        data = strategy.example()
        current.write_bytes(data)
        (folder / "heartbeat").write_text(str(time.time()))
        try:
            counts[run_target(target, current)] += 1
        except Exception as exc:  # a reader bug: keep the case
            counts["crash"] += 1
            found = folder / "found"
            found.mkdir(exist_ok=True)
            digest = hashlib.sha1(data).hexdigest()[:12]
            (found / f"{digest}{target.suffix}").write_bytes(data)
            (found / f"{digest}.txt").write_text("".join(traceback.format_exception_only(exc)))
        (folder / "counts.json").write_text(json.dumps(counts))
    current.unlink(missing_ok=True)
    return 0


def keep(corpus: Path, name: str, data: bytes, suffix: str, why: str) -> Path:
    out = corpus / name
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{hashlib.sha1(data).hexdigest()[:12]}{suffix}"
    path.write_bytes(data)
    with (corpus / name / "README.txt").open("a") as fh:
        fh.write(f"{path.name}: {why}\n")
    return path


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--only", default="")
    ap.add_argument("--corpus", default=str(ROOT / "tests" / "fuzz_corpus"))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--folder", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.worker:
        return worker(a.worker, a.seconds, Path(a.folder))
    from tests.fuzz_targets import TARGETS

    targets = [t for t in TARGETS if a.only in t.name]
    share = a.minutes * 60.0 / max(1, len(targets))
    corpus = Path(a.corpus)
    summary, found_any = {}, False
    for t in targets:
        totals = {"ok": 0, "error": 0, "crash": 0, "signal": 0, "stall": 0}
        end = time.monotonic() + share
        while time.monotonic() < end - 1:
            folder = Path(tempfile.mkdtemp(prefix=f"fuzz-{t.name}-"))
            cmd = [
                sys.executable,
                __file__,
                "--worker",
                t.name,
                "--seconds",
                str(end - time.monotonic()),
                "--folder",
                str(folder),
            ]
            log = (folder / "stderr.log").open("wb")  # a file, not a pipe: open3d's warnings would fill it
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=log)
            while proc.poll() is None:
                time.sleep(0.5)
                beat = folder / "heartbeat"
                if beat.exists() and time.time() - beat.stat().st_mtime > STALL_S:
                    proc.kill()
                    proc.wait()
                    totals["stall"] += 1
                    break
            rc = proc.returncode
            log.close()
            counts = (
                json.loads((folder / "counts.json").read_text()) if (folder / "counts.json").exists() else {}
            )
            for k, v in counts.items():
                totals[k] += v
            for f in sorted((folder / "found").glob(f"*{t.suffix}")) if (folder / "found").is_dir() else []:
                why = (folder / "found" / f"{f.stem}.txt").read_text().strip().splitlines()[-1]
                keep(corpus, t.name, f.read_bytes(), t.suffix, why)
            current = folder / f"current{t.suffix}"
            if rc != 0 and current.exists():
                kind = "stall" if rc == -9 else "signal"
                if kind == "signal":
                    totals["signal"] += 1
                err = (folder / "stderr.log").read_bytes().decode(errors="replace").strip().splitlines()
                keep(corpus, t.name, current.read_bytes(), t.suffix, f"{kind} (rc {rc}) {err[-1:]}")
            shutil.rmtree(folder, ignore_errors=True)
        totals["cases"] = (
            totals["ok"] + totals["error"] + totals["crash"] + totals["signal"] + totals["stall"]
        )
        summary[t.name] = totals
        found_any |= bool(totals["crash"] or totals["signal"] or totals["stall"])
        print(f"{t.name:24s} {json.dumps(totals)}", flush=True)
    print(
        json.dumps(
            {
                "targets": len(summary),
                "cases": sum(s["cases"] for s in summary.values()),
                "crash": sum(s["crash"] for s in summary.values()),
                "signal": sum(s["signal"] for s in summary.values()),
                "stall": sum(s["stall"] for s in summary.values()),
            }
        )
    )
    return 1 if found_any else 0


if __name__ == "__main__":
    sys.exit(main())
