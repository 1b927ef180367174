"""The HTML report: a section per kind of result present, each with a PNG plot that shows the data."""

import json

import cv2
import numpy as np
import pytest

from bimloc_addon.formats.trajectory import Trajectory, write_tum
from bimloc_addon.report import section_titles, write_report
from bimloc_addon.report.plots import error_colours, nice_ticks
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
    plots = sorted(p.name for p in (results / "report" / "plots").glob("*.png"))
    assert {"time_per_stage.png", "trajectories.png", "composite_00.png"} <= set(plots)
    for name in plots:
        assert f'plots/{name}"' in text
        img = cv2.imread(str(results / "report" / "plots" / name))
        assert img is not None and img.std() > 5, f"{name} is blank"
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


def test_plot_helpers():
    ticks = nice_ticks(0.03, 0.97)
    assert ticks[0] <= 0.03 and ticks[-1] >= 0.97 and np.allclose(np.diff(ticks), 0.2)
    c = error_colours([0.0, 0.175, 1.0], 0.05, 0.30)
    assert c.tolist() == [[0, 255, 0], [0, 255, 255], [0, 0, 255]]  # BGR green, yellow, red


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
    assert any(n.startswith("time_per_keyframe_stage") for n in plots)
    assert any("delta_d_px" in n for n in plots) and any("delta_theta_deg" in n for n in plots)
    text = path.read_text()
    assert "delta_d_reduction_pct" in text and "78.5" in text
    comp = cv2.imread(str(root / "report" / "plots" / "composite_00.png"))
    assert comp.mean() == pytest.approx(100.0, abs=1.0)  # 200 grey photo at 50 % over a black render
