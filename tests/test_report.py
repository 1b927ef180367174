"""The HTML report: a section per kind of result present, each with a plotly figure (plotly.js inline) that
shows the data; photo-over-BIM composites as PNG files."""

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from bimloc_addon.formats.trajectory import Trajectory, write_tum
from bimloc_addon.report import quantity_label, section_titles, trajectory_labels, write_report
from bimloc_addon.report.plots import PALETTE, xy_plot
from bimloc_addon.transforms import make_pose

ALL_SECTIONS = [
    "Time per stage",
    "Figures",
    "Per-frame errors",
    "Trajectories from above",
    "Photo over BIM",
    "LiDAR error along the path",
    "Object error map",
]


def _results(root):
    """A results folder with every kind of output the report knows."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "PROJECT.json").write_text(
        json.dumps(
            {
                "steps": [
                    {"label": "01-synth", "status": "ran", "seconds": 12.5},
                    {"label": "02-refine", "status": "ran", "seconds": 3.25},
                ]
            }
        )
    )
    (root / "refine").mkdir()
    per_frame = [
        {
            "frame": i,
            "error_before_m": 0.3 - 0.01 * i,
            "error_after_m": 0.03,
            "rot_before_deg": 4.0,
            "rot_after_deg": 0.5,
        }
        for i in range(20)
    ]
    photo = np.zeros((120, 160, 3), np.uint8)
    photo[:, :80] = 255
    render = np.zeros((60, 80, 3), np.uint8)
    cv2.imwrite(str(root / "refine" / "photo.png"), photo)
    cv2.imwrite(str(root / "refine" / "render.png"), render)
    (root / "refine" / "REPORT.json").write_text(
        json.dumps(
            {
                "median_error_m": 0.031,
                "ate_trans_m": {"rmse": 0.042, "max": 0.1},
                "flag": True,
                "timings_s": {"segments": 0.8, "vps": 0.4},
                "per_frame": per_frame,
                "keyframes": [{"photo": "photo.png", "render": "render.png", "name": "kf0"}],
            }
        )
    )
    t = np.arange(30) * 0.5
    write_tum(
        root / "poses_gt.txt",
        Trajectory(t, np.stack([make_pose(np.eye(3), [0.2 * i, np.sin(i / 5), 1.5]) for i in range(30)])),
    )
    (root / "lidar").mkdir()
    (root / "lidar" / "REPORT.json").write_text(
        json.dumps({"per_scan": [{"position": [0.2 * i, 0.0, 1.2], "error_m": 0.01 * i} for i in range(30)]})
    )
    (root / "OBJECTS.json").write_text(
        json.dumps(
            {
                "objects": [
                    {"position": [1.0, 2.0, 0.0], "error_m": 0.02},
                    {"position": [3.0, 1.0, 0.0], "error_m": 0.5},
                ]
            }
        )
    )
    (root / "notes.txt").write_text("not a trajectory\n")
    return root


def test_report_has_every_section_with_plots(tmp_path):
    results = _results(tmp_path / "results")
    path = write_report(results)
    assert path == results / "report" / "report.html"
    assert section_titles(path) == ALL_SECTIONS
    text = path.read_text()
    assert "median_error_m" in text and "ate_trans_m rmse" in text and "0.042" in text
    assert {"plot-time_per_stage", "plot-trajectories"} <= set(ids := plot_ids(text))
    assert any(i.startswith("plot-objects_") for i in ids)
    assert any(i.startswith("plot-per_scan_") for i in ids)
    assert "Plotly.newPlot" in text and re.search(r"<script[^>]*\bsrc=", text) is None  # offline: inlined
    assert 'plots/composite_00.png"' in text
    # The composite is half photo, half render: the photo's white half shows at 50 %.
    comp = cv2.imread(str(results / "report" / "plots" / "composite_00.png"))
    assert comp.shape == (120, 160, 3)
    assert comp[:, :80].mean() == pytest.approx(127.5, abs=1.0) and comp[:, 80:].max() == 0


def test_sections_appear_only_for_results_that_exist(tmp_path):
    root = tmp_path / "r"
    root.mkdir()
    assert section_titles(write_report(root)) == []
    assert "No results found yet" in (root / "report" / "report.html").read_text()
    (root / "RESULT.json").write_text(json.dumps({"pairs": 10, "ate_trans_m": {"rmse": 0.5}}))
    assert section_titles(write_report(root)) == ["Figures"]


def plot_ids(page: str) -> list[str]:
    """The div ids of the plotly figures drawn by a report page."""
    return re.findall(r'Plotly\.newPlot\(\s*"([^"]+)"', page)


def test_trajectory_plot_one_colour_each_readable_labels_legend_outside():
    xy = np.array([[0.0, 0.0], [1.0, 2.0]])
    names = trajectory_labels([Path("poses_gt.txt"), Path("a/refined.txt"), Path("b/refined.txt"),
                               Path("lidar/my_walk.txt")])
    assert names == ["ground truth", "refined (a)", "refined (b)", "my walk"]
    assert quantity_label("delta_d_px") == ("Δd, edge distance", "px")
    assert quantity_label("error_m") == ("error", "m")
    fig = xy_plot([(n, xy + i) for i, n in enumerate(names)], "top view")
    colours = [t.line.color for t in fig.data]
    assert colours == PALETTE[:4] and [t.name for t in fig.data] == names
    assert fig.layout.legend.y < 0 and fig.layout.legend.orientation == "h"  # below the plot area
    assert fig.layout.yaxis.scaleanchor == "x"  # metres at equal scale on both axes
    dots = xy_plot([], "errors", point_series=[("scan", xy, np.array([0.0, 1.0]))], good_bad=(0.05, 0.3))
    assert dots.data[0].marker.cmin == 0.05 and dots.data[0].marker.cmax == 0.3


def test_report_reads_what_the_steps_write(tmp_path):
    """refine's REPORT.json (frames with before/after and stage times), render-keyframes' keyframes.json,
    localize-lidar's REPORT.json beside its trajectory."""
    root = tmp_path / "res"
    (root / "kf").mkdir(parents=True)
    (root / "refined").mkdir()
    (root / "lidar").mkdir()
    frames, records = [], []
    for i in range(4):
        ts = 100.0 + i
        photo = root / f"photo_{i}.png"
        cv2.imwrite(str(photo), np.full((48, 64, 3), 200, np.uint8))
        cv2.imwrite(str(root / "kf" / f"{ts:.6f}.png"), np.zeros((48, 64, 3), np.uint8))
        records.append({"timestamp": ts, "image": f"{ts:.6f}.png"})
        frames.append(
            {
                "timestamp": ts,
                "image": str(photo),
                "flagged": False,
                "delta_d_px_before": 12.0 - i,
                "delta_d_px_after": 2.0,
                "delta_theta_deg_before": 3.0,
                "delta_theta_deg_after": None,
                "ms": {"segments": 10.0, "vps": 4.0 + i, "total": 20.0},
            }
        )
    (root / "kf" / "keyframes.json").write_text(json.dumps({"engine": "fast", "frames": records}))
    (root / "refined" / "REPORT.json").write_text(
        json.dumps(
            {"frames": frames, "summary": {"n_refined": 4, "delta_d_reduction_pct": 78.5, "method": "direct"}}
        )
    )
    t = 200.0 + np.arange(10)
    write_tum(
        root / "lidar" / "poses.txt",
        Trajectory(t, np.stack([make_pose(np.eye(3), [i, 0.0, 1.0]) for i in range(10)])),
    )
    (root / "lidar" / "REPORT.json").write_text(
        json.dumps(
            {
                "scans": [
                    {"timestamp": float(ts), "rmse_m": 0.01 * k, "state": "tracking"}
                    for k, ts in enumerate(t)
                ]
            }
        )
    )
    path = write_report(root)
    titles = section_titles(path)
    assert titles == [
        "Time per stage",
        "Figures",
        "Per-frame errors",
        "Trajectories from above",
        "Photo over BIM",
        "LiDAR error along the path",
    ]
    plots = {p.name for p in (root / "report" / "plots").glob("*.png")}
    assert {"composite_00.png", "composite_03.png"} <= plots
    text = path.read_text()
    ids = plot_ids(text)
    assert any(n.startswith("plot-time_per_keyframe_stage") for n in ids)
    assert any("delta_d_px" in n for n in ids) and any("delta_theta_deg" in n for n in ids)
    assert "delta_d_reduction_pct" in text and "78.5" in text
    comp = cv2.imread(str(root / "report" / "plots" / "composite_00.png"))
    assert comp.mean() == pytest.approx(100.0, abs=1.0)  # 200 grey photo at 50 % over a black render
