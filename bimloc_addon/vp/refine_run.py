"""A refine run over a keyframe sequence: frame listing, frame-to-pose association, one step per
keyframe (what the CLI loops over and the modal operator calls per tick), REFINED.txt and REPORT.json.

Keyframes: a folder with a TUM-style ``rgb.txt`` (``timestamp filename``) or images named by their
timestamp (``1700000000.123456.png``). Depth: 16-bit PNGs in units of 1/``depth_scale`` m, listed in a
``depth.txt`` or named like the keyframes. Association: each keyframe takes the rough pose nearest in time
within 0.02 s, else the pose interpolated between neighbours < 0.5 s apart, else it is skipped and
reported. Output: every input pose, corrected where its keyframe was refined; a keyframe matched by
interpolation passes its correction (T_refined · T_interpolated⁻¹, in the world frame) to the two
bracketing poses unless they have keyframes of their own.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..formats.file_list import read_file_list, timestamp_named
from ..formats.trajectory import Trajectory, read_tum, write_tum
from ..progress import CancelFn, ProgressFn, check_cancel, no_progress
from ..transforms import invert
from .refine import METHODS, Refiner

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


def list_frames(folder, list_name: str = "rgb.txt") -> list[tuple[float, Path]]:
    """(timestamp s, image path) of a keyframe folder, sorted by time: ``list_name`` or timestamp names."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: keyframe folder does not exist")
    listing = folder / list_name
    if listing.is_file():
        frames = read_file_list(listing, "image")
    else:  # other images in the folder (overlays, thumbnails) are not keyframes
        frames = timestamp_named(folder, IMAGE_EXTS, "image", strict=False)
    if not frames:
        raise InputError(f"{folder}: no {list_name} and no images named by their timestamp")
    return frames


def depth_for(frames, depth_dir) -> dict[float, Path]:
    """Depth image per keyframe timestamp: from ``depth.txt`` (nearest within 0.02 s) or same file names."""
    depth_dir = Path(depth_dir)
    listing = depth_dir / "depth.txt"
    out = {}
    if listing.is_file():
        entries = read_file_list(listing, "depth image")
        ts = np.array([e[0] for e in entries])
        for t, _ in frames:
            i = int(np.argmin(np.abs(ts - t))) if len(ts) else -1
            if i >= 0 and abs(ts[i] - t) <= 0.02:
                out[t] = entries[i][1]
    else:
        for t, p in frames:
            q = depth_dir / p.name
            if q.is_file():
                out[t] = q
    return out


def read_image(path: Path, flags=None) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED if flags is None else flags)
    if img is None:
        raise InputError(f"{path}: not an image cv2 can read")
    return img


class RefineRun:
    """Refine every keyframe of a sequence, one ``step()`` at a time."""

    def __init__(self, refiner: Refiner, frames: list[tuple[float, Path]], rough: Trajectory,
                 method: str = "direct", depth: dict[float, Path] | None = None, depth_scale: float = 1000.0):
        if method not in METHODS:
            raise InputError(f"--method must be one of {METHODS}, not {method!r}")
        self.refiner, self.rough, self.method = refiner, rough, method
        self.depth, self.depth_scale = depth or {}, depth_scale
        self.items, self.skipped = [], []
        for t, path in frames:
            T, how = rough.pose_at(t)
            if T is None:
                self.skipped.append({"timestamp": t, "image": str(path),
                                     "reason": "no rough pose within 0.02 s nor neighbours < 0.5 s apart"})
            else:
                self.items.append((t, path, T, how))
        self.results = []
        self.index = 0

    @property
    def total(self) -> int:
        return len(self.items)

    @property
    def done(self) -> bool:
        return self.index >= len(self.items)

    def step(self):
        """Refine the next keyframe; returns its FrameResult."""
        t, path, T, how = self.items[self.index]
        t0 = time.perf_counter()
        image = read_image(path)
        d = self.depth.get(t)
        depth = read_image(d) if d is not None else None
        load_ms = 1e3 * (time.perf_counter() - t0)
        t1 = time.perf_counter()
        res = self.refiner.refine(image, T, t, depth, self.depth_scale, self.method)
        # Correction time: the agreement measurement (BIM renders for Δd/Δθ) is reported on its own.
        res.ms["total"] = 1e3 * (time.perf_counter() - t1) - res.ms.get("evaluate", 0.0)
        res.ms["load"] = load_ms
        res.association = how
        res.image = str(path)
        self.results.append(res)
        self.index += 1
        return res

    def run(self, progress: ProgressFn = no_progress, cancelled: CancelFn | None = None):
        while not self.done:
            check_cancel(cancelled)
            res = self.step()
            state = "flagged" if res.flagged else "refined"
            progress(self.index, self.total, f"{Path(res.image).name}: {state}")
        return self.refined_trajectory(), self.report()

    def refined_trajectory(self) -> Trajectory:
        return corrected_trajectory(self.rough, [(r.timestamp, r.association, r.T_refined, r.T_rough)
                                                 for r in self.results])

    def report(self) -> dict:
        frames = [{**r.report(), "image": r.image, "association": r.association} for r in self.results]
        return {"frames": frames,
                "summary": summarize(self.method, frames, self.skipped, len(self.items) + len(self.skipped))}


def corrected_trajectory(rough: Trajectory, fits) -> Trajectory:
    """Every rough pose, corrected by the keyframe fits ``(timestamp, association, T_refined, T_rough)``:
    a keyframe matched to the nearest pose replaces it; one matched by interpolation passes its correction
    to the two bracketing poses unless they have keyframes of their own."""
    ts = rough.timestamps
    poses = rough.poses.copy()
    own = set()
    for t, how, T_refined, _T_rough in fits:
        if how == "nearest":
            i = int(np.argmin(np.abs(ts - t)))
            poses[i] = T_refined
            own.add(i)
    for t, how, T_refined, T_rough in fits:
        if how == "interpolated":
            correction = T_refined @ invert(T_rough)
            i = int(np.searchsorted(ts, t))
            for j in (i - 1, i):
                if 0 <= j < len(ts) and j not in own:
                    poses[j] = correction @ rough.poses[j]
    return Trajectory(ts.copy(), poses)


def summarize(method: str, frames: list[dict], skipped: list[dict], n_keyframes: int) -> dict:
    """REPORT.json's summary of the per-keyframe entries ``frames`` (``FrameResult.report()`` with
    image and association) and the keyframes ``skipped`` for want of a rough pose."""
    ok = [f for f in frames if not f["flagged"] and not f["partial"]]  # the paper's figures: full fits

    def paired(quantity):
        """Means before and after over the full fits where both were measured, and the cut in %."""
        pairs = [(f[f"{quantity}_before"], f[f"{quantity}_after"]) for f in ok
                 if f[f"{quantity}_before"] is not None and f[f"{quantity}_after"] is not None]
        if not pairs:
            return None, None, None
        b, a = np.mean(pairs, axis=0)
        return float(b), float(a), (100.0 * (1.0 - a / b) if b else None)

    d_b, d_a, d_cut = paired("delta_d_px")
    t_b, t_a, t_cut = paired("delta_theta_deg")
    v_b, v_a, v_cut = paired("delta_vp_deg")
    totals = [f["ms"]["total"] for f in frames]
    return {"method": method, "n_keyframes": n_keyframes,
            "n_refined": len(ok), "n_partial": sum(f["partial"] for f in frames),
            "n_flagged": sum(f["flagged"] for f in frames), "n_skipped": len(skipped),
            "skipped": skipped,
            "flag_reasons": sorted({f["reason"] for f in frames if f["flagged"]}),
            "mean_delta_d_px_before": d_b, "mean_delta_d_px_after": d_a,
            "delta_d_reduction_pct": d_cut,
            "mean_delta_theta_deg_before": t_b, "mean_delta_theta_deg_after": t_a,
            "delta_theta_reduction_pct": t_cut,
            "mean_delta_vp_deg_before": v_b, "mean_delta_vp_deg_after": v_a,
            "delta_vp_reduction_pct": v_cut,
            "median_ms_per_keyframe": float(np.median(totals)) if totals else None}


def keyframe_range(text: str) -> slice:
    """``START:STOP`` (0-based, STOP excluded, either may be left out) as a slice of the keyframe list."""
    parts = str(text).split(":")
    try:
        if len(parts) != 2:
            raise ValueError
        start, stop = (int(p) if p.strip() else None for p in parts)
    except ValueError:
        raise InputError(f"--keyframes {text!r}: expected START:STOP, e.g. 0:20 (0-based, STOP excluded)") \
            from None
    if (start is not None and start < 0) or (stop is not None and stop < 0):
        raise InputError(f"--keyframes {text!r}: START and STOP count from 0")
    return slice(start, stop)


# The last Refiner built by ``prepare`` and what it was built from, kept once ``keep_last_refiner()`` was
# called (a batch worker: the keyframe chunks and sequences of one model then load it once per worker).
_KEPT: dict = {"on": False, "key": None, "refiner": None}


def keep_last_refiner(on: bool = True) -> None:
    """Keep the last model loaded by ``prepare`` (as its Refiner) for the next ``prepare`` of the same model
    and intrinsics files (same path, size and modification time); off by default, so a UI session does not
    hold a model it has finished with."""
    if _KEPT["on"] != on:
        _KEPT.update(on=on, key=None, refiner=None)


def _file_key(path) -> tuple:
    p = Path(path).resolve()
    st = p.stat()
    return str(p), st.st_size, st.st_mtime_ns


def prepare(model_path, frames_dir, poses_path, intrinsics_path, method: str = "direct", depth_dir=None,
            depth_scale: float = 1000.0, progress: ProgressFn = no_progress,
            cancelled: CancelFn | None = None,
            refiner: Refiner | None = None, keyframes: slice | None = None) -> RefineRun:
    """Load the model (unless a ``refiner`` is given), the intrinsics, rough poses and keyframes (only
    ``keyframes``, a slice of them in time order, when given: see ``keyframe_range``)."""
    from ..bim.model import load_model
    from ..formats.intrinsics import read_intrinsics

    intr = read_intrinsics(intrinsics_path)
    rough = read_tum(poses_path)
    frames = list_frames(frames_dir)
    if keyframes is not None:
        frames = frames[keyframes]
        if not frames:
            raise InputError(f"{frames_dir}: --keyframes selects none of its {len(list_frames(frames_dir))} "
                             "keyframes")
    depth = depth_for(frames, depth_dir) if depth_dir else None
    if depth_dir and not depth:
        raise InputError(f"{depth_dir}: no depth images match the keyframes (depth.txt or same file names)")
    if refiner is None:
        key = (_file_key(model_path), _file_key(intrinsics_path)) if _KEPT["on"] else None
        if key is not None and key == _KEPT["key"]:
            refiner = _KEPT["refiner"]
        else:
            model = load_model(model_path, progress=progress, cancelled=cancelled)
            refiner = Refiner.from_model(model, intr)
            if key is not None:
                _KEPT.update(key=key, refiner=refiner)
    return RefineRun(refiner, frames, rough, method, depth, depth_scale)


def write_outputs(run: RefineRun, out_path, report_path=None, colmap_dir=None) -> tuple[Trajectory, dict]:
    traj, report = run.refined_trajectory(), run.report()
    _write(traj, report, out_path, report_path, colmap_dir, lambda: run.refiner.intr)
    return traj, report


def merge_reports(reports: list[dict]) -> dict:
    """The REPORT.json of a run over the keyframes of consecutive ``--keyframes`` ranges, from theirs (in
    range order): frames and skipped keyframes one after the other, the summary recomputed."""
    methods = {r["summary"]["method"] for r in reports}
    if len(methods) != 1:
        raise InputError(f"keyframe ranges refined with different methods ({', '.join(sorted(methods))})")
    frames = [f for r in reports for f in r["frames"]]
    skipped = [s for r in reports for s in r["summary"]["skipped"]]
    n_keyframes = sum(r["summary"]["n_keyframes"] for r in reports)
    return {"frames": frames, "summary": summarize(methods.pop(), frames, skipped, n_keyframes)}


def write_merged(reports: list[dict], poses_path, intrinsics_path, out_path, report_path=None,
                 colmap_dir=None) -> tuple[Trajectory, dict]:
    """REFINED.txt, REPORT.json and the COLMAP model exactly as one run over all the ranges' keyframes
    writes them (the poses are read back from the ranges' reports, which hold them at full precision)."""
    from ..formats.intrinsics import read_intrinsics

    report = merge_reports(reports)
    fits = [(f["timestamp"], f["association"], np.array(f["pose_refined"], dtype=np.float64),
             np.array(f["pose_rough"], dtype=np.float64)) for f in report["frames"]]
    traj = corrected_trajectory(read_tum(poses_path), fits)
    _write(traj, report, out_path, report_path, colmap_dir, lambda: read_intrinsics(intrinsics_path))
    return traj, report


def _write(traj: Trajectory, report: dict, out_path, report_path, colmap_dir, intrinsics) -> None:
    from ..fileio import write_json

    write_tum(out_path, traj, header=f"refined by bimloc refine --method {report['summary']['method']}")
    if report_path:
        write_json(report_path, report)
    if colmap_dir:
        from ..formats.colmap import write_colmap

        write_colmap(colmap_dir, intrinsics(),
                     [(Path(f["image"]).name, np.array(f["pose_refined"])) for f in report["frames"]])
