"""The report's plots as plotly figures (zoom, hover, legend outside the data) and the photo-over-BIM image.

Figures are embedded in report.html as ``<div>`` + JSON by ``figure_html``; plotly.js itself is inlined once
per page (``plotly_js``), so the report opens offline. Units: metres for positions and errors (report's
world frame, the top view is x right / y up at equal scale), seconds or milliseconds where a label says so.
"""

from __future__ import annotations

import numpy as np

# One colour per series (plotly's default qualitative palette, D3 category10).
PALETTE = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"]
ERROR_SCALE = [[0.0, "#00c800"], [0.5, "#ffff00"], [1.0, "#ff0000"]]  # green -> yellow -> red
# Legend below the plot area, so it never covers the data.
_XY_HOVER = "x %{x:.3f} m<br>y %{y:.3f} m"
_LEGEND = {"orientation": "h", "yanchor": "top", "y": -0.18, "xanchor": "left", "x": 0.0}


def _layout(fig, title: str, xlabel: str, ylabel: str, height: int) -> None:
    fig.update_layout(title=title, xaxis_title=xlabel, yaxis_title=ylabel, height=height,
                      template="plotly_white", legend=_LEGEND, margin={"l": 70, "r": 20, "t": 50, "b": 80},
                      hovermode="closest")


def _finite(a) -> np.ndarray:
    """As floats, non-finite values as None (JSON null: a gap in a line)."""
    a = np.asarray(a, float)
    return np.where(np.isfinite(a), a, None)


def line_plot(series, title="", xlabel="", ylabel="", height=360):
    """``series``: list of (label, x, y); one line (with markers) per series, in palette order."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for i, (label, x, y) in enumerate(series):
        fig.add_trace(go.Scatter(x=_finite(x), y=_finite(y), name=label, mode="lines+markers",
                                 line={"color": PALETTE[i % len(PALETTE)], "width": 2}, marker={"size": 5}))
    _layout(fig, title, xlabel, ylabel, height)
    return fig


def bar_plot(labels, values, title="", unit=""):
    """Horizontal bars, one per label (top to bottom in the given order), value and ``unit`` at the end."""
    import plotly.graph_objects as go

    values = np.asarray(values, float)
    fig = go.Figure(go.Bar(x=values, y=list(labels), orientation="h",
                           text=[f"{v:.2f} {unit}" for v in values], textposition="outside", cliponaxis=False,
                           marker_color=[PALETTE[i % len(PALETTE)] for i in range(len(values))],
                           hovertemplate="%{y}: %{x:.3f} " + unit + "<extra></extra>"))
    _layout(fig, title, unit, "", 120 + 30 * len(values))
    fig.update_yaxes(autorange="reversed", automargin=True)
    fig.update_xaxes(range=[0, 1.2 * float(values.max()) if values.size and values.max() > 0 else 1.0])
    return fig


def xy_plot(series, title="", point_series=(), good_bad=(0.05, 0.30)):
    """Top view in metres (x right, y up, equal scale): ``series`` of (label, Nx2) as lines, and
    ``point_series`` of (label, Nx2, errors in m or None) as dots coloured green at ``good_bad[0]`` or
    below through yellow to red at ``good_bad[1]`` or above (grey where the error is unknown)."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for i, (label, xy) in enumerate(series):
        mode = "lines" if len(xy) > 1 else "markers"  # a one-pose trajectory as a dot
        fig.add_trace(go.Scatter(x=xy[:, 0], y=xy[:, 1], name=label, mode=mode,
                                 line={"color": PALETTE[i % len(PALETTE)], "width": 2}, marker={"size": 8},
                                 hovertemplate=label + "<br>" + _XY_HOVER + "<extra></extra>"))
    for label, xy, err in point_series:
        marker = {"size": 9, "color": "#7f7f7f"}
        if err is not None and np.isfinite(err).any():
            marker.update(color=np.nan_to_num(err, nan=good_bad[0]), colorscale=ERROR_SCALE, cmin=good_bad[0],
                          cmax=good_bad[1], colorbar={"title": "error (m)"})
        text = [f"{e:.3f} m" for e in (err if err is not None else [np.nan] * len(xy))]
        fig.add_trace(go.Scatter(x=xy[:, 0], y=xy[:, 1], name=label, mode="markers", marker=marker, text=text,
                                 hovertemplate=_XY_HOVER + "<br>error %{text}<extra></extra>"))
    _layout(fig, title, "x (m)", "y (m)", 560)
    fig.update_layout(showlegend=True)  # also for a single trajectory: its name is the legend
    fig.update_yaxes(scaleanchor="x", scaleratio=1)
    return fig


def plotly_js() -> str:
    """plotly.js (minified, the version bundled with the plotly package) for one inline ``<script>``."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()


def figure_html(fig, div_id: str) -> str:
    """The figure as a ``<div id=div_id>`` and the script that draws it (plotly.js loaded by the page)."""
    return fig.to_html(full_html=False, include_plotlyjs=False, div_id=div_id,
                       config={"displaylogo": False, "responsive": True})


def composite(photo: np.ndarray, render: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """The photo over the BIM render (resized to the photo), ``alpha`` = photo weight; BGR uint8."""
    import cv2

    if render.shape[:2] != photo.shape[:2]:
        render = cv2.resize(render, (photo.shape[1], photo.shape[0]), interpolation=cv2.INTER_AREA)
    if render.ndim == 2:
        render = cv2.cvtColor(render, cv2.COLOR_GRAY2BGR)
    if photo.ndim == 2:
        photo = cv2.cvtColor(photo, cv2.COLOR_GRAY2BGR)
    return cv2.addWeighted(photo[:, :, :3], alpha, render[:, :, :3], 1.0 - alpha, 0.0)
