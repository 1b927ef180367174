"""The batch page: one row per project (status, time, headline figures, link to its report).

``write_batch_page(out_dir, summaries)`` writes ``out_dir/batch.html`` and ``out_dir/BATCH.json`` from the
PROJECT.json summaries a batch run returns; headline figures are the ATE RMSE of every ``RESULT.json``
(evaluate) under each project's out folder.
"""

from __future__ import annotations

import html
import json
import os
import time
from pathlib import Path

from ..fileio import write_json, write_text
from . import STYLE

HEADLINE = ("ate_trans_m", "ate_rot_deg")


def headline_figures(out: Path) -> dict[str, float]:
    """``<RESULT.json path relative to out> ate_trans_m`` -> RMSE, for every evaluate result."""
    figures = {}
    for path in sorted(out.rglob("RESULT.json")):
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        for key in HEADLINE:
            value = data.get(key, {}).get("rmse") if isinstance(data, dict) else None
            if isinstance(value, int | float):
                figures[f"{path.parent.relative_to(out).as_posix()} {key}"] = value
    return figures


def _seconds(summary: dict) -> float:
    return sum(s.get("seconds", 0.0) for s in summary.get("steps", []) if s.get("status") == "ran")


def write_batch_page(out_dir, summaries: list[dict]) -> Path:
    """``out_dir/batch.html`` (and BATCH.json); returns the page's path."""
    out_dir = Path(out_dir).resolve()
    rows, records = [], []
    for s in summaries:
        out = Path(s["out"])
        figures = headline_figures(out)
        report = s.get("report")
        link = (f"<a href='{html.escape(Path(os.path.relpath(report, out_dir)).as_posix())}'>report</a>"
                if report else "")
        errors = [f"{e['label']}: {e['error']}" for e in s.get("steps", []) if e.get("error")]
        status = s.get("status", "done")
        figure_text = "<br>".join(f"{html.escape(k)} = {v:.4g}" for k, v in figures.items())
        rows.append(
            f"<tr><td>{html.escape(s['name'])}</td><td>{html.escape(status)}</td>"
            f"<td>{_seconds(s):.1f} s</td><td>{figure_text}</td><td>{link}</td>"
            f"<td>{'<br>'.join(map(html.escape, errors))}</td></tr>"
        )
        records.append({"name": s["name"], "project": s["project"], "out": s["out"], "status": status,
                        "seconds": _seconds(s), "figures": figures, "report": report, "errors": errors})
    page = (
        f"<!doctype html><html><head><meta charset='utf-8'><title>BIMLoc batch</title><style>{STYLE}</style>"
        f"</head><body><h1>BIMLoc batch</h1><p>{len(summaries)} project(s), written "
        f"{time.strftime('%Y-%m-%d %H:%M:%S')}.</p><table><tr><th>project</th><th>status</th><th>time</th>"
        f"<th>headline figures</th><th>report</th><th>errors</th></tr>{''.join(rows)}</table></body></html>\n"
    )
    write_json(out_dir / "BATCH.json", {"projects": records})
    path = out_dir / "batch.html"
    write_text(path, page)
    return path
