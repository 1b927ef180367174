"""Localize a scan sequence in a BIM map and collect deviations: the engine behind ``localize-lidar`` and
the ``bimloc.localize_lidar`` operator.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ConvergenceError, InputError
from ..formats.trajectory import Trajectory, read_tum
from ..progress import CancelFn, ProgressFn, no_progress
from ..transforms import apply
from .deviations import DeviationCollector, DeviationConfig
from .initial_pose import initial_pose_global
from .map import BimMap, map_from_model, read_map
from .scans import Scan, open_scans
from .tracker import DEGRADED, LOST, RECOVERED, TRACKING, TrackerConfig, track


@dataclass
class LocalizationResult:
    trajectory: Trajectory  # localized scans only, sensor-to-world
    reports: list  # ScanReport per scan, localized or not
    deviations: dict | None
    init_method: str
    preview: dict = field(default_factory=dict)  # scan index -> world points (subsampled), for display
    surfaces: list = field(default_factory=list)  # learned not-in-BIM surfaces (dicts)
    map_cache: dict | None = None
    left_out: list = field(default_factory=list)  # elements the scans kept seeing off their planned place,
    # left out of the tracker's map (labels with the scan from which): not deviations, see ``deviations``

    def summary(self) -> dict:
        times = [r.time_ms for r in self.reports]
        return {"n_scans": len(self.reports), "n_localized": len(self.trajectory),
                "n_tracking": sum(r.state == TRACKING for r in self.reports),
                "n_degraded": sum(r.state == DEGRADED for r in self.reports),
                "n_lost": sum(r.state == LOST for r in self.reports),
                "n_recovered": sum(r.state == RECOVERED for r in self.reports),
                "median_time_ms": float(np.median(times)) if times else None,
                "median_cpu_ms": float(np.median([r.cpu_ms for r in self.reports])) if times else None,
                "median_fitness": float(np.median([r.fitness for r in self.reports])) if times else None,
                "init": self.init_method, "map_cache": self.map_cache}

    def constraints(self) -> list[dict]:
        """Runs of consecutive scans constrained the same way: which directions came from the map and
        which from the prediction (``constrained_by``), with the state and the largest sigma."""
        out = []
        for r in self.reports:
            held = r.constrained_by.get("prediction", [])
            key = (r.state, tuple(held))
            if out and out[-1]["_key"] == key and out[-1]["to_scan"] == r.index - 1:
                cur = out[-1]
                cur["to_scan"] = r.index
                cur["max_sigma_m"] = max(cur["max_sigma_m"], r.sigma_m)
            else:
                out.append({"_key": key, "from_scan": r.index, "to_scan": r.index, "state": r.state,
                            "from_map": r.constrained_by.get("map", []), "from_prediction": list(held),
                            "max_sigma_m": r.sigma_m})
        for c in out:
            del c["_key"]
        return out

    def losses(self) -> list[dict]:
        """Episodes where tracking was lost (a gap in the stream or failed scans) and how each ended."""
        out, cur = [], None
        for r in self.reports:
            if r.state == LOST or r.gap_s is not None:
                if cur is None:
                    cur = {"from_t": r.timestamp - (r.gap_s or 0.0), "gap_s": r.gap_s, "lost_scans": [],
                           "recovered_at": None, "recovery": None}
                if r.state == LOST:
                    cur["lost_scans"].append(r.index)
            if cur is not None and r.state != LOST:
                cur.update(recovered_at=r.index, to_t=r.timestamp, recovery=r.recovery)
                out.append(cur)
                cur = None
        if cur is not None:
            out.append(cur)
        return out

    def report(self) -> dict:
        return {"summary": self.summary(), "losses": self.losses(), "constraints": self.constraints(),
                "not_in_bim_surfaces": self.surfaces, "left_out_of_tracking_map": self.left_out,
                "scans": [r.to_dict() for r in self.reports],
                "deviations": None if self.deviations is None else deviations_json(self.deviations)}


def deviations_json(dev: dict) -> dict:
    return {k: v for k, v in dev.items() if k not in ("points", "labels")}


def load_map(map_path=None, model_path=None, density_pts_m2: float = 50.0, cache: bool = True) -> BimMap:
    if (map_path is None) == (model_path is None):
        raise InputError("give exactly one of --map MAP.ply or --model MODEL.ifc")
    return read_map(map_path) if map_path is not None else map_from_model(model_path, density_pts_m2,
                                                                           cache=cache)


def initial_pose(first: Scan, bim_map: BimMap, init_path=None, pairs_path=None, global_init: bool = False,
                 config: TrackerConfig | None = None, init_pose=None) -> tuple[np.ndarray, str]:
    """The first scan's pose: given (a 4x4), INIT.txt's first pose, point pairs (scan frame -> BIM) or
    global registration."""
    given = sum(x is not None for x in (init_path, pairs_path, init_pose)) + bool(global_init)
    if given != 1:
        raise InputError("give exactly one of --init INIT.txt, --init-pairs PAIRS.json or --global-init")
    if init_pose is not None:
        return np.asarray(init_pose, dtype=np.float64), "given"
    if init_path is not None:
        return read_tum(init_path).poses[0], "init"
    if pairs_path is not None:
        from ..align import read_pairs, solve_pairs

        src, dst = read_pairs(pairs_path)
        return solve_pairs(src, dst).matrix, "pairs"
    return initial_pose_global(bim_map, first, config), "global"


def localize(bim_map: BimMap, scans, init_path=None, pairs_path=None, global_init: bool = False,
             config: TrackerConfig | None = None, odometry_path=None, deviations: bool = True,
             deviation_config: DeviationConfig | None = None, preview_points: int = 0,
             progress: ProgressFn = no_progress, cancelled: CancelFn | None = None,
             total: int = 0, init_pose=None) -> LocalizationResult:
    """Track ``scans`` (an iterable of Scan) and, with ``deviations``, collect as-built deviations.
    ``preview_points`` > 0 keeps that many world points per localized scan for display."""
    it = iter(scans)
    try:
        first = next(it)
    except StopIteration:
        raise InputError("no scans to localize") from None
    T0, how = initial_pose(first, bim_map, init_path, pairs_path, global_init, config, init_pose)
    odometry = read_tum(odometry_path) if odometry_path is not None else None
    collector = DeviationCollector(bim_map, deviation_config or DeviationConfig()) if deviations else None
    preview: dict[int, np.ndarray] = {}
    rng = np.random.default_rng(0)

    def on_scan(scan, report, T):
        if T is None:
            return
        pw = apply(T, scan.points)
        if collector is not None and report.state == TRACKING:  # a pose the evidence vouches for
            collector.add(report.index, pw, T[:3, 3])
        if preview_points:
            preview[report.index] = pw[rng.choice(len(pw), min(preview_points, len(pw)), replace=False)]

    def chained():
        yield first
        yield from it

    reports, stamps, poses, tracker = track(bim_map, chained(), T0, config, odometry, on_scan, progress,
                                            cancelled, total, return_tracker=True)
    if not len(stamps):
        raise ConvergenceError(f"no scan could be localized (first scan {first.source}, "
                               f"{reports[0].n_matched} BIM matches: {reports[0].reason}); "
                               "check the initial pose")
    surfaces = tracker.surfaces.surfaces
    dev = collector.result(surfaces) if collector is not None else None
    if dev is not None:
        dev["not_in_bim_surfaces"] = [s.to_dict() for s in surfaces]
    return LocalizationResult(Trajectory(stamps, poses), reports, dev, how, preview,
                              [s.to_dict() for s in surfaces], bim_map.cache, list(tracker.suspects.values()))


def open_sequence(scans_dir=None, bag=None, topic=None, rate_hz=None):
    """(iterator of scans, number of scans when known cheaply)."""
    from .scans import list_scan_folder

    total = len(list_scan_folder(scans_dir, rate_hz)) if scans_dir is not None else 0
    return open_scans(scans_dir, bag, topic, rate_hz), total
