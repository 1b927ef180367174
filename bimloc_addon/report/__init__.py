"""The HTML report: ``write_report(results_dir, out_dir)`` -> ``out_dir/report.html`` with interactive plots.

It reads what the steps left under ``results_dir`` and writes a section for each kind of result found:

- time per stage: ``PROJECT.json`` (the batch runner's steps and seconds), any JSON with
  ``"timings_s": {stage: seconds}``, and per-keyframe stage times ``frames[i]["ms"]`` (refine's REPORT.json);
- figures: top-level numbers (and ``{"rmse": …}`` entries, and those of a ``"summary"`` table) of every
  ``RESULT.json`` / ``REPORT.json``;
- per-frame quantities before/after: ``"per_frame"`` or ``"frames"`` records with ``<q>_before`` /
  ``<q>_after`` keys (refine: ``delta_d_px_before``…, or ``error_before_m``-style keys), one plot each;
- trajectories from above: TUM files (``timestamp tx ty tz qx qy qz qw``) under ``results_dir``;
- LiDAR error along the path: ``"per_scan": [{"position": [x, y, z], "error_m": …}]``, or
  localize-lidar's ``"scans"`` (``timestamp``, ``rmse_m``) placed with the TUM trajectory beside them;
- the object error map: ``"objects": [{"position": [x, y, z], "error_m": …}]`` or OBJECTS.json
  ``"tracks"`` (positions only);
- photo over BIM per keyframe: ``"keyframes": [{"photo", "render", "name"}]``, or refine frames
  (``image``, ``timestamp``) matched by timestamp to render-keyframes' ``keyframes.json`` records.

Plots are plotly figures (report/plots.py) embedded in the page with plotly.js inlined, so report.html opens
offline (zoom, hover); only the photo-over-BIM composites are PNG files under ``out_dir/plots``.
"""

from __future__ import annotations

import html
import json
import time
from pathlib import Path

import numpy as np

from ..fileio import atomic_path, write_text

MAX_JSON_BYTES = 20_000_000
MAX_TRAJECTORIES = 6
MAX_COMPOSITES = 12


def _json_files(root: Path, skip: Path) -> list[Path]:
    out = []
    for p in sorted(root.rglob("*.json")):
        if skip in p.parents or p.name.startswith(".") or p.stat().st_size > MAX_JSON_BYTES:
            continue
        if len(p.relative_to(root).parts) > 5:
            continue
        out.append(p)
    return out


def _load(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def is_tum_file(path: Path) -> bool:
    """Does the first data line of ``path`` have the 8 numbers of a TUM pose?"""
    try:
        with open(path, encoding="utf-8") as f:
            for line in f:
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                parts = line.split()
                return len(parts) == 8 and all(_is_number(p) for p in parts)
    except (OSError, UnicodeDecodeError):
        return False
    return False


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _save_png(path: Path, img) -> None:
    import cv2

    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"{path}: could not write PNG")


class _Report:
    def __init__(self, results_dir: Path, out_dir: Path):
        self.root, self.out = results_dir, out_dir
        self.plots = out_dir / "plots"
        self.sections: list[tuple[str, str]] = []
        self.n_figures = 0
        self.jsons = [(p, d) for p in _json_files(results_dir, out_dir) if (d := _load(p)) is not None]

    def rel(self, path: Path) -> str:
        return html.escape(str(Path(path).relative_to(self.out)))

    def image(self, name: str, img, caption: str) -> str:
        path = self.plots / f"{name}.png"
        _save_png(path, img)
        return (
            f'<figure><img src="{self.rel(path)}" alt="{html.escape(caption)}"><figcaption>'
            f"{html.escape(caption)}</figcaption></figure>"
        )

    def figure(self, name: str, fig, caption: str) -> str:
        """A plotly figure as a ``<figure>`` of the page (``name`` gives its div id ``plot-<name>``)."""
        from .plots import figure_html

        self.n_figures += 1
        return (f'<figure class="plot">{figure_html(fig, "plot-" + name)}<figcaption>'
                f"{html.escape(caption)}</figcaption></figure>")

    def add(self, title: str, body: str) -> None:
        self.sections.append((title, body))

    def source(self, path: Path) -> str:
        return html.escape(str(path.relative_to(self.root)) if self.root in path.parents else str(path))


def _timing(rep: _Report) -> None:
    """Wall time per project step, and the mean time per keyframe stage (the VP paper's Figure 7)."""
    from .plots import bar_plot

    labels, values = [], []
    for path, data in rep.jsons:
        if path.name == "PROJECT.json" and isinstance(data.get("steps"), list):
            for s in data["steps"]:
                if isinstance(s, dict) and isinstance(s.get("seconds"), int | float):
                    labels.append(f"{s.get('label', s.get('command', '?'))} ({s.get('status', '')})")
                    values.append(float(s["seconds"]))
        timings = data.get("timings_s") if isinstance(data, dict) else None
        if isinstance(timings, dict):
            for stage, sec in timings.items():
                if isinstance(sec, int | float):
                    labels.append(f"{path.parent.name}/{stage}")
                    values.append(float(sec))
    body = []
    if labels:
        body.append(
            rep.figure(
                "time_per_stage",
                bar_plot(labels, values, "Time per step", "s"),
                f"wall time per step, total {sum(values):.1f} s",
            )
        )
    for n, (path, data) in enumerate(rep.jsons):
        per_stage: dict[str, list[float]] = {}
        for f in _frame_rows(data):
            if isinstance(f.get("ms"), dict):
                for stage, ms in f["ms"].items():
                    if stage != "total" and isinstance(ms, int | float):
                        per_stage.setdefault(stage, []).append(float(ms))
        if per_stage:
            names = list(per_stage)
            means = [float(np.mean(per_stage[k])) for k in names]
            count = max(len(v) for v in per_stage.values())
            body.append(
                rep.figure(
                    f"time_per_keyframe_stage_{n}",
                    bar_plot(names, means, f"Mean time per keyframe stage ({count} keyframes)", "ms"),
                    f"mean time per keyframe and stage ({rep.source(path)})",
                )
            )
    if body:
        rep.add("Time per stage", "".join(body))


def _flatten_figures(data: dict) -> dict:
    out = {}
    for key, value in data.items():
        if isinstance(value, bool):
            continue
        if isinstance(value, int | float):
            out[key] = value
        elif isinstance(value, dict) and isinstance(value.get("rmse"), int | float):
            out[f"{key} rmse"] = value["rmse"]
    return out


def _figures(rep: _Report) -> None:
    rows = []
    for path, data in rep.jsons:
        if path.name in ("RESULT.json", "REPORT.json") and isinstance(data, dict):
            figures = _flatten_figures(data)
            if isinstance(data.get("summary"), dict):
                figures.update(_flatten_figures(data["summary"]))
            for key, value in figures.items():
                rows.append(
                    f"<tr><td>{rep.source(path)}</td><td>{html.escape(key)}</td><td>{value:.6g}</td></tr>"
                )
    if rows:
        rep.add(
            "Figures",
            "<table><tr><th>file</th><th>figure</th><th>value</th></tr>" + "".join(rows) + "</table>",
        )


def _frame_rows(data) -> list[dict]:
    """Per-frame records: ``per_frame`` (any step) or ``frames`` (refine's REPORT.json)."""
    if not isinstance(data, dict):
        return []
    rows = data.get("per_frame", data.get("frames"))
    return [f for f in rows if isinstance(f, dict)] if isinstance(rows, list) else []


def _number(value) -> float:
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else np.nan


def _per_frame(rep: _Report) -> None:
    """A plot per quantity that frames give before and after (``<q>_before``/``<q>_after`` or
    ``error_before_m``-style ``<q>_before_<unit>``)."""
    from .plots import line_plot

    body = []
    for n, (path, data) in enumerate(rep.jsons):
        rows = _frame_rows(data)
        if not rows:
            continue
        x = np.array([_number(f.get("frame", i)) for i, f in enumerate(rows)])
        pairs = {}
        for key in rows[0]:
            for before, after in (("_before", "_after"), ("_before_", "_after_")):
                if before in key and key.replace(before, after, 1) in rows[0]:
                    pairs[key.replace(before, "_" if before.endswith("_") else "", 1).strip("_")] = (
                        key,
                        key.replace(before, after, 1),
                    )
        for q, (kb, ka) in pairs.items():
            series = [
                (label, x, np.array([_number(f.get(k)) for f in rows]))
                for label, k in (("before", kb), ("after", ka))
            ]
            if not any(np.isfinite(y).any() for _l, _x, y in series):
                continue
            name, unit = quantity_label(q)
            img = line_plot(series, f"{name} per frame", "frame", f"{name} ({unit})" if unit else name)
            body.append(rep.figure(f"per_frame_{n}_{q}", img,
                                   f"{name} per frame ({q}), before and after ({rep.source(path)})"))
    if body:
        rep.add("Per-frame errors", "".join(body))


# Readable names of refine's per-frame quantities (REPORT.json keys without their unit).
QUANTITY_NAMES = {"delta_d": "Δd, edge distance", "delta_vp": "Δvp, vanishing points",
                  "delta_theta": "Δθ, rotation"}


def quantity_label(q: str) -> tuple[str, str]:
    """(readable name, unit) of a per-frame quantity key such as ``delta_d_px`` or ``error_m``."""
    stem, _, unit = q.rpartition("_")
    return (QUANTITY_NAMES.get(stem, stem.replace("_", " ")), unit) if stem else (q, "")


def _trajectories(rep: _Report) -> None:
    from ..formats.trajectory import read_tum
    from .plots import xy_plot

    series = []
    for path in sorted(rep.root.rglob("*.txt")):
        if rep.out in path.parents or len(series) >= MAX_TRAJECTORIES or not is_tum_file(path):
            continue
        try:
            traj = read_tum(path)
        except Exception:  # a file that only looks like TUM: leave it out of the plot
            continue
        xy = np.array([T[:2, 3] for T in traj.poses])
        if len(xy):
            series.append((path, xy))
    if series:
        names = trajectory_labels([p.relative_to(rep.root) for p, _xy in series])
        pairs = list(zip(names, series, strict=True))
        caption = "; ".join(f"{n}: {p.relative_to(rep.root).as_posix()}" for n, (p, _xy) in pairs)
        fig = xy_plot([(n, xy) for n, (_p, xy) in pairs], "Trajectories (top view)")
        rep.add("Trajectories from above", rep.figure("trajectories", fig, caption))


# Readable names for the trajectory files the steps write (the file stem otherwise, underscores as spaces).
TRAJECTORY_NAMES = {"poses_gt": "ground truth", "poses_rough": "rough (input)", "poses_refined": "refined",
                    "refined": "refined", "scans_gt": "LiDAR ground truth",
                    "scans_init": "LiDAR initial guess", "trajectory": "LiDAR trajectory"}


def trajectory_labels(relpaths) -> list[str]:
    """A legend label per trajectory file (paths relative to the results folder): its readable name (case
    ignored), with its folder in front where two files would get the same name."""
    names = [TRAJECTORY_NAMES.get(p.stem.lower(), p.stem.replace("_", " ")) for p in relpaths]
    return [f"{n} ({p.parent.as_posix()})" if names.count(n) > 1 and p.parent.parts else n
            for n, p in zip(names, relpaths, strict=True)]


def _positions_errors(items) -> tuple[np.ndarray, np.ndarray]:
    pos, err = [], []
    for item in items:
        if isinstance(item, dict) and isinstance(item.get("position"), list) and len(item["position"]) >= 2:
            pos.append([float(v) for v in item["position"][:2]])
            err.append(_number(item.get("error_m", item.get("rmse_m"))))
    return np.array(pos, float).reshape(-1, 2), np.array(err, float)


def _scan_items(path: Path, data: dict) -> list[dict]:
    """LiDAR records with positions: ``per_scan`` as given, or localize-lidar's ``scans`` (timestamp,
    rmse_m) placed with the TUM trajectory beside the report whose timestamps match them best."""
    if isinstance(data.get("per_scan"), list):
        return data["per_scan"]
    scans = [s for s in data.get("scans", []) if isinstance(s, dict) and "timestamp" in s and "rmse_m" in s]
    if not scans:
        return []
    from ..formats.trajectory import read_tum

    times = np.array([_number(s["timestamp"]) for s in scans])
    best, best_hits = None, 0
    for txt in sorted(path.parent.glob("*.txt")):
        if not is_tum_file(txt):
            continue
        try:
            traj = read_tum(txt)
        except Exception:  # not a trajectory after all
            continue
        idx = np.clip(np.searchsorted(traj.timestamps, times), 0, len(traj.timestamps) - 1)
        hits = np.abs(traj.timestamps[idx] - times) < 1e-3
        if hits.sum() > best_hits:
            best, best_hits = (traj, idx, hits), int(hits.sum())
    if best is None:
        return []
    traj, idx, hits = best
    return [
        {"position": traj.poses[i][:3, 3].tolist(), "error_m": s["rmse_m"]}
        for s, i, ok in zip(scans, idx, hits, strict=True)
        if ok
    ]


def _error_maps(rep: _Report, good_m: float, bad_m: float) -> None:
    from .plots import line_plot, xy_plot

    for key, title in (("per_scan", "LiDAR error along the path"), ("objects", "Object error map")):
        body = []
        for n, (path, data) in enumerate(rep.jsons):
            if not isinstance(data, dict):
                continue
            if key == "per_scan":
                items = _scan_items(path, data)
            else:
                items = data.get("objects")
                if items is None and isinstance(data.get("tracks"), dict):
                    items = [
                        {"position": np.asarray(t["positions"], float).mean(axis=0).tolist()}
                        for t in data["tracks"].values()
                        if isinstance(t, dict) and t.get("positions")
                    ]
            if not isinstance(items, list) or not items:
                continue
            xy, err = _positions_errors(items)
            if not len(xy):
                continue
            label = "scan" if key == "per_scan" else "object"
            img = xy_plot([], title, point_series=[(label, xy, err)], good_bad=(good_m, bad_m))
            body.append(
                rep.figure(
                    f"{key}_{n}", img, f"{title}: green <= {good_m} m, red >= {bad_m} m ({rep.source(path)})"
                )
            )
            if key == "per_scan" and np.isfinite(err).any():
                dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
                img = line_plot([("error", dist, err)], title, "distance along path (m)", "error (m)")
                body.append(rep.figure(f"{key}_{n}_along", img, f"{title} ({rep.source(path)})"))
        if body:
            rep.add(title, "".join(body))


def _keyframe_pairs(rep: _Report) -> list[tuple[str, Path, Path]]:
    """(name, photo, BIM render) per keyframe: ``keyframes`` lists, or refine frames (photo ``image``,
    ``timestamp``) matched to render-keyframes' keyframes.json records by timestamp."""
    pairs, renders = [], {}
    for path, data in rep.jsons:
        if path.name == "keyframes.json" and isinstance(data, dict) and isinstance(data.get("frames"), list):
            for r in data["frames"]:
                if isinstance(r, dict) and isinstance(r.get("image"), str) and "timestamp" in r:
                    renders[round(_number(r["timestamp"]), 3)] = path.parent / r["image"]
    for path, data in rep.jsons:
        frames = data.get("keyframes") if isinstance(data, dict) else None
        if isinstance(frames, list):
            for kf in frames:
                if (
                    isinstance(kf, dict)
                    and isinstance(kf.get("photo"), str)
                    and isinstance(kf.get("render"), str)
                ):
                    pairs.append(
                        (
                            str(kf.get("name", Path(kf["photo"]).stem)),
                            path.parent / kf["photo"],
                            path.parent / kf["render"],
                        )
                    )
        elif path.name != "keyframes.json":
            for f in _frame_rows(data):
                render = renders.get(round(_number(f.get("timestamp")), 3))
                if render is not None and isinstance(f.get("image"), str):
                    pairs.append((Path(f["image"]).stem, path.parent / f["image"], render))
    return pairs


def _composites(rep: _Report) -> None:
    import cv2

    from .plots import composite

    body = []
    for name, photo_p, render_p in _keyframe_pairs(rep)[:MAX_COMPOSITES]:
        photo, render = (
            cv2.imread(str(photo_p), cv2.IMREAD_COLOR),
            cv2.imread(str(render_p), cv2.IMREAD_COLOR),
        )
        if photo is None or render is None:
            continue
        body.append(
            rep.image(f"composite_{len(body):02d}", composite(photo, render), f"{name}: photo over BIM")
        )
    if body:
        rep.add("Photo over BIM", '<div class="grid">' + "".join(body) + "</div>")


STYLE = """body{font-family:sans-serif;margin:2em;max-width:1100px}img{max-width:100%;border:1px solid #ccc}
figure.plot{border:1px solid #ddd}
table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 8px;text-align:left}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(320px,1fr));gap:8px}
figure{margin:0 0 1em 0}"""


def write_report(
    results_dir, out_dir=None, title: str = "BIMLoc report", good_m: float = 0.05, bad_m: float = 0.30
) -> Path:
    """Write ``out_dir/report.html`` (default ``results_dir/report``) and its plots; returns its path."""
    results_dir = Path(results_dir).resolve()
    out_dir = Path(out_dir).resolve() if out_dir is not None else results_dir / "report"
    out_dir.mkdir(parents=True, exist_ok=True)
    rep = _Report(results_dir, out_dir)
    for section in (_timing, _figures, _per_frame, _trajectories, _composites):
        section(rep)
    _error_maps(rep, good_m, bad_m)
    body = (
        "".join(f'<section id="{section_id(t)}"><h2>{html.escape(t)}</h2>{b}</section>'
                for t, b in rep.sections)
        or "<p>No results found yet: run some steps first.</p>"
    )
    script = ""
    if rep.n_figures:  # plotly.js inline (about 4.6 MB), so the page needs no network
        from .plots import plotly_js

        script = f"<script>{plotly_js()}</script>"
    page = (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{STYLE}</style>{script}</head><body><h1>{html.escape(title)}</h1>"
        f"<p>Results in {html.escape(str(results_dir))}, written {time.strftime('%Y-%m-%d %H:%M:%S')}.</p>"
        f"{body}</body></html>\n"
    )
    path = out_dir / "report.html"
    write_text(path, page)
    return path


def section_id(title: str) -> str:
    """The ``id`` of a section's ``<section>`` element: its title in lower case, words joined by "-"."""
    import re

    return re.sub(r"[^a-z0-9]+", "-", title.lower()).strip("-")


def section_titles(report_html) -> list[str]:
    """The section headings of a written report (for tests and the panel)."""
    import re

    return [
        html.unescape(t) for t in re.findall(r"<h2>(.*?)</h2>", Path(report_html).read_text(encoding="utf-8"))
    ]
