"""The report in a real headless Chromium (Debian's ``chromium``; tools/sysdeps.sh installs it): plotly.js
runs offline from the page itself, every figure is drawn (``svg.main-svg``), and a screenshot of each section
shows its content (plots in their trace colours). Screenshots are kept under the test's tmp folder."""

import importlib.util
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from bimloc_addon.formats.trajectory import Trajectory, write_tum
from bimloc_addon.report import section_id, section_titles, write_report
from bimloc_addon.report.plots import PALETTE
from bimloc_addon.transforms import make_pose

_spec = importlib.util.spec_from_file_location(
    "report_screenshot", Path(__file__).resolve().parent.parent / "tools" / "report_screenshot.py")
shots = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(shots)
pytestmark = pytest.mark.skipif(
    shots.chromium() is None,
    reason="no chromium on PATH (Debian: apt-get install chromium; tools/sysdeps.sh does)")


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
    dom, layout = shots.load(report)
    n_figures = len(re.findall(r'Plotly\.newPlot\(\s*"', report.read_text(encoding="utf-8")))
    assert n_figures >= 7
    # plotly marks each graph div it has drawn and gives it svg.main-svg layers
    assert dom.count("js-plotly-plot") >= n_figures, "plotly.js did not draw the figures (offline page?)"
    assert dom.count('class="main-svg"') >= n_figures
    assert [b[0] for b in layout["boxes"]] == [section_id(t) for t in titles]

    pngs = shots.shoot(report, layout, tmp_path / "shots")
    assert list(pngs) == [section_id(t) for t in titles]
    for sid, png in pngs.items():
        crop = cv2.imread(str(png), cv2.IMREAD_COLOR)
        assert crop is not None and crop.shape[1] == shots.WIDTH and crop.std() > 5, f"section {sid} is blank"
        if sid in ("time-per-stage", "per-frame-errors", "trajectories-from-above"):
            assert _has_colour(crop, PALETTE[0]) and _has_colour(crop, PALETTE[1]), f"{sid}: no trace colours"
        if sid in ("lidar-error-along-the-path", "object-error-map"):  # green .. red error dots
            assert _has_colour(crop, "#00c800", tol=40) and _has_colour(crop, "#ff0000", tol=40), sid
