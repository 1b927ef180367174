"""Screenshots of a report's sections in headless Chromium (Debian's ``chromium``), for tests and the README.

    python tools/report_screenshot.py REPORT.html --out DIR [--only trajectories-from-above ...]

``load(report)`` opens a copy of report.html with a probe script that, after plotly has drawn, writes each
``<section>``'s box (CSS px from the page top) into the DOM; ``--dump-dom`` returns that DOM and a second
run screenshots the whole page at its height, which ``shoot`` crops into one PNG per section
(``section-<id>.png``).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
from pathlib import Path

WIDTH = 1200  # CSS px; the report's body is at most 1100 px wide
PROBE = """<script>window.addEventListener('load', () => setTimeout(() => {
  const boxes = [...document.querySelectorAll('section')].map(s => {
    const r = s.getBoundingClientRect(); return [s.id, r.top + scrollY, r.height]; });
  const pre = document.createElement('pre'); pre.id = 'boxes';
  pre.textContent = JSON.stringify({boxes, height: document.documentElement.scrollHeight});
  document.body.appendChild(pre); }, 500));</script>"""


def chromium() -> str | None:
    """The Chromium executable on PATH, or None."""
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


def run_chromium(url: str, *args: str, height: int = 900) -> str:
    """Headless Chromium on ``url`` (JS given 15 s of virtual time), its stdout."""
    cmd = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--mute-audio",
           f"--window-size={WIDTH},{height}", "--virtual-time-budget=15000", *args, url]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    if out.returncode != 0:
        raise RuntimeError(f"chromium failed ({out.returncode}): {out.stderr[-2000:]}")
    return out.stdout


def load(report: Path) -> tuple[str, dict]:
    """(the DOM after the page's scripts ran, {"boxes": [[section id, top, height], …], "height": px})."""
    probe = report.with_name(".probe.html")
    probe.write_text(report.read_text(encoding="utf-8").replace("</body>", PROBE + "</body>"), "utf-8")
    try:
        dom = run_chromium(probe.as_uri(), "--dump-dom")
    finally:
        probe.unlink()
    found = re.search(r'<pre id="boxes">(.*?)</pre>', dom, re.S)
    if found is None:
        raise RuntimeError(f"{report}: the page's scripts did not finish")
    return dom, json.loads(found.group(1))


def shoot(report: Path, layout: dict, out_dir: Path, only=()) -> dict[str, Path]:
    """One PNG per section (``only``: those ids) cropped from a full-page screenshot; {id: path}."""
    import cv2

    out_dir.mkdir(parents=True, exist_ok=True)
    page_png = out_dir / "page.png"
    run_chromium(report.as_uri(), f"--screenshot={page_png}", height=int(layout["height"]) + 20)
    page = cv2.imread(str(page_png), cv2.IMREAD_COLOR)
    page_png.unlink()
    shots = {}
    for sid, top, height in layout["boxes"]:
        if only and sid not in only:
            continue
        shots[sid] = out_dir / f"section-{sid}.png"
        cv2.imwrite(str(shots[sid]), page[int(top):int(top + height)], [cv2.IMWRITE_PNG_COMPRESSION, 9])
    return shots


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path)
    ap.add_argument("--out", type=Path, default=Path("."))
    ap.add_argument("--only", nargs="*", default=(),
                    help="section ids (the title in lower case, words joined by -)")
    args = ap.parse_args(argv)
    report = args.report.resolve()
    _dom, layout = load(report)
    for sid, path in shoot(report, layout, args.out, args.only).items():
        print(sid, path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
