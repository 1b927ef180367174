"""Vanishing-point detection: synthetic corridors, York Urban (10 photos with ground truth), tiled rooms.

York Urban (../shared/data/vanishing_points/yud_dev): per-VP angular error (|cos|, best one-to-one
matching) of the prior-free estimate from our LSD segments, against the labelled VPs (``vp``, not
exactly orthogonal) and their orthogonalised set (``vp_orthogonal``), the same estimator fed the
dataset's hand-labelled segments (LinesAndVP.mat: an upper bound for the estimator), and the local
search from the orthogonal ground truth turned by 2–5°. Rendered tiled rooms (640x480, f = 500 px,
pinhole, mild and strong barrel distortion): rotation error from a 2–5° prior. Times per image: LSD
(lines) and VP estimation (vps), median CPU time. Synthetic corridors (bench_refine's cached
``synth --preset corridor --small`` sequences): rotation error from the rough poses against poses_gt.txt.
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path

import numpy as np

from bench.common import write_section

YUD = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "vanishing_points" / "yud_dev"
YUD_F, YUD_PP = 674.918, (307.551, 251.454)


# --- synthetic images ---------------------------------------------------------------------------

def tiled_room(intr_pin, T_wc, lo=(-2.0, -1.5, 0.0), hi=(20.0, 1.5, 3.0), tile_m=0.5, noise=2.0,
               seed=0) -> np.ndarray:
    """uint8 image of the inside of an axis-aligned box (metres) whose faces are tiled with squares of
    ``tile_m``, seen by the pinhole camera ``intr_pin`` at ``T_wc``, with Gaussian noise (grey levels)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    u, v = np.meshgrid(np.arange(intr_pin.width, dtype=float), np.arange(intr_pin.height, dtype=float))
    d = np.stack([(u - intr_pin.cx) / intr_pin.fx, (v - intr_pin.cy) / intr_pin.fy, np.ones_like(u)], -1)
    d = d @ T_wc[:3, :3].T
    o = T_wc[:3, 3]
    t_best, gray = np.full(u.shape, np.inf), np.zeros(u.shape)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis in range(3):
            a, b = [i for i in range(3) if i != axis]
            for bound, shade in ((lo[axis], 0.35 + 0.1 * axis), (hi[axis], 0.55 + 0.1 * axis)):
                t = (bound - o[axis]) / d[..., axis]
                t = np.where(t > 1e-6, t, np.inf)
                p = o + np.where(np.isfinite(t), t, 0.0)[..., None] * d
                tile = (np.floor(p[..., a] / tile_m) + np.floor(p[..., b] / tile_m)) % 2
                closer = t < t_best
                t_best = np.where(closer, t, t_best)
                gray = np.where(closer, shade + 0.25 * tile, gray)
    img = gray * 255 + np.random.default_rng(seed).normal(scale=noise, size=gray.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def room_image(intr, T_wc, **kw) -> np.ndarray:
    """The tiled room as the (possibly distorted) camera ``intr`` records it."""
    import cv2

    pin = intr.covering_pinhole()
    img = tiled_room(pin, T_wc, **kw)
    if not intr.has_distortion:
        return img
    mx, my = intr.distortion_remap(pin)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR)


def random_room_pose(rng) -> np.ndarray:
    from bimloc_addon.transforms import pose_from_yaw_pitch_roll

    return pose_from_yaw_pitch_roll([rng.uniform(0, 8), rng.uniform(-0.8, 0.8), rng.uniform(1.2, 1.8)],
                                    np.radians(rng.uniform(-40, 40)), np.radians(rng.uniform(-10, 5)),
                                    np.radians(rng.uniform(-5, 5)))


def perturb(R: np.ndarray, rng, lo_deg=2.0, hi_deg=5.0) -> np.ndarray:
    """R turned about a random axis by an angle uniform in [lo_deg, hi_deg]."""
    from bimloc_addon.transforms import rotvec_to_matrix

    axis = rng.normal(size=3)
    axis *= np.radians(rng.uniform(lo_deg, hi_deg)) / np.linalg.norm(axis)
    return rotvec_to_matrix(axis) @ R


# --- York Urban ---------------------------------------------------------------------------------

def yud_images(root: Path = YUD):
    """(name, BGR image, gt directions 3x3 (columns, y down), orthogonal gt, hand-labelled endpoints)."""
    import cv2
    import scipy.io as sio

    flip = np.diag([1.0, -1.0, 1.0])  # the .mat directions have y up
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        gt = flip @ sio.loadmat(d / f"{d.name}GroundTruthVP_CamParams.mat")["vp"]
        gt_o = flip @ sio.loadmat(d / f"{d.name}GroundTruthVP_Orthogonal_CamParams.mat")["vp_orthogonal"]
        lines = sio.loadmat(d / f"{d.name}LinesAndVP.mat")["lines"].reshape(-1, 4)
        yield d.name, cv2.imread(str(d / f"{d.name}.jpg")), gt, gt_o, lines


def vp_errors_deg(R: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Angular errors (deg) of the three gt directions (columns) against the estimate's columns, under
    the one-to-one matching with the least total error; directions compared by |cos|."""
    C = np.clip(np.abs(gt.T @ R), 0.0, 1.0)
    best = None
    for p in itertools.permutations(range(3)):
        e = np.degrees(np.arccos([C[i, p[i]] for i in range(3)]))
        if best is None or e.sum() < best.sum():
            best = e
    return best


def _stats(x) -> dict:
    x = np.asarray(x, dtype=np.float64)
    return {"median": float(np.median(x)), "mean": float(x.mean()), "p90": float(np.percentile(x, 90)),
            "max": float(x.max()), "n": int(len(x))}


def bench_yud() -> dict:
    from bimloc_addon.camera import Intrinsics
    from bimloc_addon.vp import detect_segments, estimate_prior_free, estimate_with_prior
    from bimloc_addon.vp.segments import segments_from_endpoints

    intr = Intrinsics(640, 480, YUD_F, YUD_F, *YUD_PP)
    rng = np.random.default_rng(0)
    rows = {"lsd": [], "lsd_orth": [], "hand": [], "hand_orth": [], "prior": [], "t_lines": [], "t_vps": [],
            "t_prior": [], "flagged": 0}
    for _name, img, gt, gt_o, lines in yud_images():
        t_lines = []
        for _ in range(3):
            t0 = time.process_time()
            segs = detect_segments(img, intr)
            t_lines.append(time.process_time() - t0)
        t_vps = []
        for _ in range(3):
            t0 = time.process_time()
            res = estimate_prior_free(segs)
            t_vps.append(time.process_time() - t0)
        rows["flagged"] += int(res.flagged)
        rows["t_lines"].append(1000 * np.median(t_lines))
        rows["t_vps"].append(1000 * np.median(t_vps))
        rows["lsd"] += vp_errors_deg(res.R_cam_from_manhattan, gt).tolist()
        rows["lsd_orth"] += vp_errors_deg(res.R_cam_from_manhattan, gt_o).tolist()
        hand = estimate_prior_free(segments_from_endpoints(lines, intr))
        rows["hand"] += vp_errors_deg(hand.R_cam_from_manhattan, gt).tolist()
        rows["hand_orth"] += vp_errors_deg(hand.R_cam_from_manhattan, gt_o).tolist()
        R_gt = gt_o * np.sign(np.linalg.det(gt_o))
        t0 = time.process_time()
        local = estimate_with_prior(segs, perturb(R_gt, rng))
        rows["t_prior"].append(1000 * (time.process_time() - t0))
        rows["prior"] += vp_errors_deg(local.R_cam_from_manhattan, gt_o).tolist()
    return rows


def bench_rooms(n_views: int = 12) -> dict:
    from bimloc_addon.camera import Intrinsics
    from bimloc_addon.transforms import rotation_error_rad
    from bimloc_addon.vp import detect_segments, estimate_from_pose
    from bimloc_addon.vp.segments import max_line_bend_px

    cams = {"pinhole": (), "k1=-0.05": (-0.05, 0.01, 0.0, 0.0, 0.0), "k1=-0.28": (-0.28, 0.07, 0.0, 0.0, 0.0)}
    out = {}
    for name, coeffs in cams.items():
        intr = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5, "opencv" if coeffs else "none", coeffs)
        for tile_m in (0.5, 4.0):
            rng = np.random.default_rng(1)
            err, t_lines, t_vps, flagged = [], [], [], 0
            for i in range(n_views):
                T_wc = random_room_pose(rng)
                img = room_image(intr, T_wc, tile_m=tile_m, seed=i)
                t0 = time.process_time()
                segs = detect_segments(img, intr)
                t1 = time.process_time()
                res = estimate_from_pose(segs, perturb(T_wc[:3, :3], rng))
                t2 = time.process_time()
                flagged += int(res.flagged)
                err.append(np.degrees(rotation_error_rad(res.R_cam_from_manhattan.T, T_wc[:3, :3])))
                t_lines.append(1000 * (t1 - t0))
                t_vps.append(1000 * (t2 - t1))
            out[f"{name}, tiles {tile_m} m"] = {
                "err_deg": _stats(err), "ms_lines": float(np.median(t_lines)),
                "ms_vps": float(np.median(t_vps)), "flagged": flagged, "bend_px": max_line_bend_px(intr),
                "undistort": segs.undistorted}
    return out


def bench_corridors(seeds=(0, 1, 2)) -> dict:
    """The detector on the synthetic corridor keyframes (``synth --preset corridor --small``, cached by
    bench_refine), rough pose as prior, the BIM's directions from model.ifc."""
    import json

    import cv2

    from bench.bench_refine import sequence
    from bimloc_addon.bim.model import load_model
    from bimloc_addon.formats.intrinsics import read_intrinsics
    from bimloc_addon.formats.trajectory import read_tum
    from bimloc_addon.transforms import rotation_error_rad
    from bimloc_addon.vp import detect_segments, estimate_from_pose, rotation_wc_from_manhattan
    from bimloc_addon.vp.bim_directions import dominant_directions

    err, rough_err, t_lines, t_vps = [], [], [], []
    counts = {"frames": 0, "degenerate": 0, "flagged": 0, "flagged_degenerate": 0, "worse": 0}
    for seed in seeds:
        d = sequence(seed)
        intr = read_intrinsics(d / "intrinsics.json")
        gt, rough = read_tum(d / "poses_gt.txt"), read_tum(d / "poses_rough.txt")
        v, f, _ = load_model(d / "model.ifc").combined()
        M = dominant_directions(v, f)
        for i, kf in enumerate(json.loads((d / "manifest.json").read_text())["keyframes"]):
            img = cv2.imread(str(d / kf["rgb"]), cv2.IMREAD_GRAYSCALE)
            t0 = time.process_time()
            segs = detect_segments(img, intr)
            t1 = time.process_time()
            res = estimate_from_pose(segs, rough.poses[i][:3, :3], M)
            t2 = time.process_time()
            t_lines.append(1000 * (t1 - t0))
            t_vps.append(1000 * (t2 - t1))
            R = rotation_wc_from_manhattan(res.R_cam_from_manhattan, M)
            e = np.degrees(rotation_error_rad(R, gt.poses[i][:3, :3]))
            e0 = np.degrees(rotation_error_rad(rough.poses[i][:3, :3], gt.poses[i][:3, :3]))
            degenerate = bool(kf.get("degenerate"))
            counts["frames"] += 1
            counts["degenerate"] += degenerate
            counts["flagged"] += res.flagged
            counts["flagged_degenerate"] += res.flagged and degenerate
            counts["worse"] += e > e0 + 1e-9
            if not res.flagged:
                err.append(e)
                rough_err.append(e0)
    return {"err_deg": _stats(err), "rough_err_deg": _stats(rough_err), "ms_lines": float(np.median(t_lines)),
            "ms_vps": float(np.median(t_vps)), **counts, "seeds": list(seeds)}


def main():
    data: dict = {}
    lines = []
    c = bench_corridors()
    data["corridors"] = c
    e = c["err_deg"]
    rough_median = c["rough_err_deg"]["median"]
    lines += [f"Synthetic corridor keyframes (`synth --preset corridor --small`, seeds {c['seeds']}, "
              "640×480, Blender renders with lens distortion), rough pose (2–5°) as prior, directions from "
              "model.ifc:", "",
              "| frames | degenerate (built) | flagged | of them degenerate | accepted: median | p90 | max "
              "| rough median | worse than rough | ms lines | ms VPs |",
              "|---|---|---|---|---|---|---|---|---|---|---|",
              f"| {c['frames']} | {c['degenerate']} | {c['flagged']} | {c['flagged_degenerate']} | "
              f"{e['median']:.3f}° | {e['p90']:.3f}° | {e['max']:.3f}° | {rough_median:.2f}° | "
              f"{c['worse']} | {c['ms_lines']:.1f} | {c['ms_vps']:.1f} |", "",
              "Flagged frames keep their rough pose; the non-degenerate ones among them see lines along one "
              "direction only (a wall with a door or pilaster edge).", ""]
    if YUD.is_dir():
        y = bench_yud()
        data["york_urban"] = {k: (_stats(v) if isinstance(v, list) else v) for k, v in y.items()}
        lines += ["York Urban (10 photos, 30 VPs, f = 674.9 px), per-VP angular error in degrees:", "",
                  "| segments → estimator | ground truth | median | mean | p90 | max | ms lines | ms VPs |",
                  "|---|---|---|---|---|---|---|---|"]
        t_l, t_v, t_p = (float(np.median(y[k])) for k in ("t_lines", "t_vps", "t_prior"))
        for key, seg, gt, tl, tv in (("lsd", "LSD → prior-free", "labelled", t_l, t_v),
                                     ("lsd_orth", "LSD → prior-free", "orthogonal", t_l, t_v),
                                     ("prior", "LSD → 2–5° prior", "orthogonal", t_l, t_p),
                                     ("hand", "hand-labelled → prior-free", "labelled", None, None),
                                     ("hand_orth", "hand-labelled → prior-free", "orthogonal", None, None)):
            s = _stats(y[key])
            ms = f"{tl:.1f} | {tv:.1f}" if tl is not None else "– | –"
            lines.append(f"| {seg} | {gt} | {s['median']:.2f} | {s['mean']:.2f} | {s['p90']:.2f} | "
                         f"{s['max']:.2f} | {ms} |")
        lines += ["", f"Frames flagged: {y['flagged']} of 10.", ""]
    rooms = bench_rooms()
    data["rooms"] = rooms
    lines += ["Rendered tiled rooms (640×480, f = 500 px, 12 views each), rotation error from a 2–5° prior, "
              "degrees:", "",
              "| camera, tiles | undistort | median | p90 | max | flagged | ms lines | ms VPs |",
              "|---|---|---|---|---|---|---|---|"]
    for name, r in rooms.items():
        e = r["err_deg"]
        lines.append(f"| {name} | {r['undistort']} | {e['median']:.3f} | {e['p90']:.3f} | {e['max']:.3f} | "
                     f"{r['flagged']} | {r['ms_lines']:.1f} | {r['ms_vps']:.1f} |")
    import os

    lines += ["", "Times: median CPU time of this process per image (`time.process_time`), since "
              f"the machine is shared (load average {os.getloadavg()[0]:.1f} on 2 cores when the run ended): "
              "wall time on an idle machine is about the same, under load it is longer."]
    title = "Vanishing points: corridors, York Urban, rendered rooms"
    write_section("vp_detect", title, "\n".join(lines), data)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
