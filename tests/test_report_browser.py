"""The report in a real headless Chromium (Debian's ``chromium``; tools/sysdeps.sh installs it): plotly.js
runs offline from the page itself, every figure is drawn (``svg.main-svg``), and a screenshot of each section
shows its content (plots in their trace colours). Screenshots are kept under the test's tmp folder."""

import importlib.util
import json
import re
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from bimloc_addon.formats.trajectory import Trajectory, write_tum
from bimloc_addon.report import section_id, section_titles, write_report
from bimloc_addon.report.plots import PALETTE
from bimloc_addon.transforms import make_pose

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium on PATH (Debian: apt-get install chromium; tools/sysdeps.sh does)")
WIDTH = 1200
# Appended to a copy of the page: after load, the sections' boxes (CSS px) go into the DOM for --dump-dom.
PROBE = """<script>window.addEventListener('load', () => setTimeout(() => {
  const boxes = [...document.querySelectorAll('section')].map(s => {
    const r = s.getBoundingClientRect(); return [s.id, r.top + scrollY, r.height]; });
  const pre = document.createElement('pre'); pre.id = 'boxes';
  pre.textContent = JSON.stringify({boxes, height: document.documentElement.scrollHeight});
  document.body.appendChild(pre); }, 500));</script>"""


def _chromium(url: str, *args: str, height: int = 900) -> str:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--mute-audio",
           f"--window-size={WIDTH},{height}", "--virtual-time-budget=15000", *args, url]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout


def _results(tmp_path: Path) -> Path:
    """test_report.py's results folder with every kind of output, and a second trajectory (refined poses
    0.3 m beside the ground truth)."""
    spec = importlib.util.spec_from_file_location("test_report", Path(__file__).with_name("test_report.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    root = mod._results(tmp_path / "results")
    t = np.arange(30, dtype=float)
    poses = np.stack([make_pose(np.eye(3), [0.2 * i, np.sin(i / 5) + 0.3, 1.5]) for i in range(30)])
    write_tum(root / "refine" / "poses_refined.txt", Trajectory(t, poses))
    return root


def _has_colour(img: np.ndarray, hex_rgb: str, tol: int = 12, min_px: int = 30) -> bool:
    rgb = np.array([int(hex_rgb[i:i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(img[:, :, ::-1].astype(int) - rgb).max(axis=2) <= tol).sum()) >= min_px


def test_every_section_renders_in_chromium(tmp_path):
    report = write_report(_results(tmp_path))
    titles = section_titles(report)
    probe = report.with_name("probe.html")
    page = report.read_text(encoding="utf-8")
    probe.write_text(page.replace("</body>", PROBE + "</body>"), encoding="utf-8")

    dom = _chromium(probe.as_uri(), "--dump-dom")
    n_figures = len(re.findall(r'Plotly\.newPlot\(\s*"', page))
    assert n_figures >= 7
    # plotly marks each graph div it has drawn and gives it svg.main-svg layers
    assert dom.count("js-plotly-plot") >= n_figures, "plotly.js did not draw the figures (offline page?)"
    assert dom.count('class="main-svg"') >= n_figures
    layout = json.loads(re.search(r'<pre id="boxes">(.*?)</pre>', dom, re.S).group(1))
    assert [b[0] for b in layout["boxes"]] == [section_id(t) for t in titles]

    shot = tmp_path / "page.png"
    _chromium(probe.as_uri(), f"--screenshot={shot}", height=int(layout["height"]) + 20)
    page = cv2.imread(str(shot), cv2.IMREAD_COLOR)
    assert page is not None and page.shape[1] == WIDTH
    for sid, top, height in layout["boxes"]:
        crop = page[int(top):int(top + height)]
        cv2.imwrite(str(tmp_path / f"section-{sid}.png"), crop)
        assert crop.size and crop.std() > 5, f"section {sid} is blank"
        if sid in ("time-per-stage", "per-frame-errors", "trajectories-from-above"):
            assert _has_colour(crop, PALETTE[0]) and _has_colour(crop, PALETTE[1]), f"{sid}: no trace colours"
        if sid in ("lidar-error-along-the-path", "object-error-map"):  # green .. red error dots
            assert _has_colour(crop, "#00c800", tol=40) and _has_colour(crop, "#ff0000", tol=40), sid
