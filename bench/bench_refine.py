"""Pose refinement on synthetic corridor sequences with ground truth (``synth --preset corridor --small``,
several seeds): the paper's Δd/Δθ reductions, ground-truth rotation/translation errors, flags on the
degenerate frames, and the time per keyframe of ``direct`` (without and with depth), ``seed`` in-process
and ``seed`` starting a fresh Python + bpy process that loads the IFC and renders (Workbench) for every
correction step — the paper's architecture — all in this one run."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import ROOT, write_section
from bimloc_addon.blender_bridge import blender_tools

SEEDS = (0, 1, 2)
CACHE = ROOT / "out" / "bench_refine"
FRESH_PROCESS_KEYFRAMES = 2

# One correction step of the paper's architecture: a new interpreter imports bpy, loads the IFC, renders
# one Workbench view at the pose and exits.
RENDER_ONCE = r"""
import sys, json
import numpy as np
sys.path.insert(0, sys.argv[1])
from bimloc_addon.bim.model import load_model
from bimloc_addon.formats.intrinsics import read_intrinsics
from bimloc_addon.render.keyframes import render_keyframes
model = load_model(sys.argv[2])
intr = read_intrinsics(sys.argv[3])
T = np.array(json.loads(sys.argv[4]))
from bimloc_addon.blender_bridge import blender_tools
render_keyframes(model, intr.pinhole(), [0.0], [T], sys.argv[5], engine="workbench",
                 render_views=blender_tools().render_views)
"""


def sequence(seed: int) -> Path:
    """The cached synthetic sequence of this seed (generated when missing)."""
    out = CACHE / f"corridor_small_{seed}"
    if not (out / "manifest.json").is_file():
        from bimloc_addon.synth.presets import generate

        generate("corridor", out, seed=seed, small=True, render_views=blender_tools().render_views)
    return out


def errors(gt, T) -> tuple[float, float]:
    from bimloc_addon.transforms import rotation_error_rad

    return float(np.degrees(rotation_error_rad(gt[:3, :3], T[:3, :3]))), float(
        np.linalg.norm(gt[:3, 3] - T[:3, 3])
    )


def true_vp_distance(refiner, T, T_gt) -> float | None:
    """Mean pixel distance between the VPs a camera at T sees and the keyframe's TRUE VPs (at T_gt),
    over the VPs finite in both: the paper's Δd with exact keyframe VPs instead of detected ones."""
    from bimloc_addon.vp.bim_directions import predicted_vps

    a, _ = predicted_vps(T[:3, :3], refiner.M, refiner.pin)
    b, _ = predicted_vps(T_gt[:3, :3], refiner.M, refiner.pin)
    d = [float(np.linalg.norm(u.px - v.px)) for u, v in zip(a, b, strict=True)
         if u.px is not None and v.px is not None]
    return float(np.mean(d)) if d else None


def run_method(folder: Path, refiner, method: str, depth: bool):
    """Refine a sequence; returns per-frame rows and the report summary."""
    from bimloc_addon.formats.trajectory import read_tum
    from bimloc_addon.vp.refine_run import prepare

    gt = read_tum(folder / "poses_gt.txt")
    manifest = json.loads((folder / "manifest.json").read_text())
    degenerate = {round(k["timestamp"], 3): k.get("degenerate") for k in manifest["keyframes"]}
    run = prepare(
        folder / "model.ifc",
        folder,
        folder / "poses_rough.txt",
        folder / "intrinsics.json",
        method,
        folder if depth else None,
        refiner=refiner,
    )
    rows = []
    for _ in range(run.total):
        c0 = time.process_time()
        res = run.step()
        cpu_ms = 1e3 * (time.process_time() - c0) - res.ms.get("evaluate", 0.0)  # without the Δd measurement
        T_gt, _ = gt.pose_at(res.timestamp)
        r0, t0 = errors(T_gt, res.T_rough)
        r1, t1 = errors(T_gt, res.T_refined)
        rows.append(
            {
                "timestamp": res.timestamp,
                "degenerate": degenerate.get(round(res.timestamp, 3)),
                "flagged": res.flagged,
                "partial": res.partial,
                "reason": res.reason,
                "rot_before_deg": r0,
                "rot_after_deg": r1,
                "tr_before_m": t0,
                "tr_after_m": t1,
                "ms": res.ms["total"],
                "cpu_ms": cpu_ms,
                "steps": res.steps,
                "dd": (res.agreement_before.get("delta_d_px"), res.agreement_after.get("delta_d_px")),
                "dd_true": (true_vp_distance(refiner, res.T_rough, T_gt),
                            true_vp_distance(refiner, res.T_refined, T_gt)),
                "dth": (
                    res.agreement_before.get("delta_theta_deg"),
                    res.agreement_after.get("delta_theta_deg"),
                ),
                "T_rough": res.T_rough,
                "image": res.image,
            }
        )
    return rows, run.report()["summary"]


def fresh_process_seed(folder: Path, refiner, rows) -> dict:
    """``seed`` on the first keyframes refined in full, rendering each step in a fresh bpy process."""
    import cv2

    from bimloc_addon.formats.trajectory import read_tum
    from bimloc_addon.vp.refine_run import read_image
    from bimloc_addon.vp.seed import seed_refine

    gt = read_tum(folder / "poses_gt.txt")
    picked = [r for r in rows if not r["flagged"] and not r["partial"]][:FRESH_PROCESS_KEYFRAMES]
    per_frame, step_s = [], []
    with tempfile.TemporaryDirectory(prefix="bimloc-fresh-") as tmp:

        def render_gray(T):
            t0 = time.perf_counter()
            subprocess.run(
                [
                    sys.executable,
                    "-c",
                    RENDER_ONCE,
                    str(ROOT),
                    str(folder / "model.ifc"),
                    str(folder / "intrinsics.json"),
                    json.dumps(np.asarray(T).tolist()),
                    tmp,
                ],
                check=True,
                capture_output=True,
            )
            step_s.append(time.perf_counter() - t0)
            return cv2.imread(str(Path(tmp) / "0.000000.png"), cv2.IMREAD_GRAYSCALE)

        for r in picked:
            t0 = time.perf_counter()
            res = seed_refine(
                refiner, read_image(Path(r["image"])), r["T_rough"], r["timestamp"], render_gray
            )
            T_gt, _ = gt.pose_at(r["timestamp"])
            per_frame.append(
                {
                    "timestamp": r["timestamp"],
                    "s": time.perf_counter() - t0,
                    "steps": res.steps,
                    "rot_after_deg": errors(T_gt, res.T_refined)[0],
                }
            )
    return {
        "frames": per_frame,
        "s_per_step": float(np.median(step_s)) if step_s else None,
        "s_per_keyframe": float(np.mean([f["s"] for f in per_frame])) if per_frame else None,
    }


def summarise(rows) -> dict:
    full = [r for r in rows if not r["flagged"] and not r["partial"]]

    def pct(vals, q):
        return float(np.percentile(vals, q)) if len(vals) else None

    def reduction(key):
        pairs = np.array([r[key] for r in full if None not in r[key]], dtype=float)
        return None if not len(pairs) else float(100 * (1 - pairs[:, 1].mean() / pairs[:, 0].mean()))

    moved = [r for r in rows if not r["flagged"]]
    worse = [
        r
        for r in moved
        if r["rot_after_deg"] > r["rot_before_deg"] + 0.05 or r["tr_after_m"] > r["tr_before_m"] + 0.01
    ]
    return {
        "n": len(rows),
        "n_full": len(full),
        "n_partial": sum(r["partial"] for r in rows),
        "n_flagged": sum(r["flagged"] for r in rows),
        "n_built_degenerate": sum(bool(r["degenerate"]) for r in rows),
        "n_degenerate_flagged": sum(bool(r["degenerate"]) and r["flagged"] for r in rows),
        "n_worse_than_rough": len(worse),
        "n_degenerate_worse": sum(bool(r["degenerate"]) for r in worse),
        "dd_reduction_pct": reduction("dd"),
        "dd_true_reduction_pct": reduction("dd_true"),
        "dth_reduction_pct": reduction("dth"),
        "rot_before_median_deg": pct([r["rot_before_deg"] for r in full], 50),
        "rot_median_deg": pct([r["rot_after_deg"] for r in full], 50),
        "rot_p90_deg": pct([r["rot_after_deg"] for r in full], 90),
        "tr_before_median_m": pct([r["tr_before_m"] for r in full], 50),
        "tr_median_m": pct([r["tr_after_m"] for r in full], 50),
        "tr_p90_m": pct([r["tr_after_m"] for r in full], 90),
        "ms_median": pct([r["ms"] for r in rows if not r["flagged"]], 50),
        "cpu_ms_median": pct([r["cpu_ms"] for r in rows if not r["flagged"]], 50),
        "steps_mean": float(np.mean([r["steps"] for r in full])) if full else None,
    }


def main():
    import os

    from bimloc_addon.bim.model import load_model
    from bimloc_addon.formats.intrinsics import read_intrinsics
    from bimloc_addon.vp.refine import Refiner

    folders = [sequence(s) for s in SEEDS]
    load = os.getloadavg()[0]
    variants = {
        "direct": ("direct", False),
        "direct + depth": ("direct", True),
        "seed (in-process)": ("seed", False),
    }
    rows = {name: [] for name in variants}
    fresh = []
    for folder in folders:
        refiner = Refiner.from_model(
            load_model(folder / "model.ifc"), read_intrinsics(folder / "intrinsics.json")
        )
        for name, (method, depth) in variants.items():
            r, _ = run_method(folder, refiner, method, depth)
            rows[name] += r
        if folder == folders[0]:
            fresh.append(fresh_process_seed(folder, refiner, rows["seed (in-process)"]))
    stats = {name: summarise(r) for name, r in rows.items()}
    fr = fresh[0]
    seed_ms = stats["seed (in-process)"]["ms_median"]
    direct_ms = stats["direct"]["ms_median"]
    lines = [
        "| variant | keyframes (full / partial / flagged) | Δd cut | Δd cut vs true VPs | Δθ cut "
        "| rot. error median / p90 (°) | transl. error median / p90 (cm) | ms per keyframe (wall / CPU) "
        "| steps |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, s in stats.items():
        lines.append(
            f"| {name} | {s['n_full']} / {s['n_partial']} / {s['n_flagged']} | "
            f"{s['dd_reduction_pct']:.1f}% | {s['dd_true_reduction_pct']:.1f}% | "
            f"{s['dth_reduction_pct']:.1f}% | {s['rot_median_deg']:.3f} / {s['rot_p90_deg']:.3f} | "
            f"{100 * s['tr_median_m']:.1f} / {100 * s['tr_p90_m']:.1f} | {s['ms_median']:.0f} / "
            f"{s['cpu_ms_median']:.0f} | {s['steps_mean'] or 0:.1f} |"
        )
    if fr["s_per_keyframe"]:
        lines.append(
            f"| seed, fresh bpy process per step ({len(fr['frames'])} keyframes, seed {SEEDS[0]}) "
            "| – | – | – | – | "
            f"{np.median([f['rot_after_deg'] for f in fr['frames']]):.3f} (median) | – | "
            f"{1e3 * fr['s_per_keyframe']:.0f} / – | {np.mean([f['steps'] for f in fr['frames']]):.1f} |"
        )
    d = stats["direct"]
    text = "\n".join(lines) + (
        "\n\nΔd and Δθ compare the keyframe's detected VPs and horizon with those detected in the fast BIM "
        "render at the pose, as the paper measures them (means over the fully refined keyframes); 'vs true "
        "VPs' measures Δd against the keyframe's exact VPs (from poses_gt.txt), free of detection noise. "
        "Times exclude that measurement (its renders)."
        f"\n\nSequences: `synth --preset corridor --small` seeds {list(SEEDS)}, {d['n']} keyframes (640x480, "
        f"OpenCV distortion, Workbench renders of the as-built model with a moved column and clutter; the "
        f"rough poses are 2–5° / 0.1–0.3 m off). Errors are against poses_gt.txt over the fully refined "
        f"keyframes (before: median {d['rot_before_median_deg']:.2f}° / "
        f"{100 * d['tr_before_median_m']:.1f} cm). "
        f"Built degenerate: {d['n_built_degenerate']} (flagged {d['n_degenerate_flagged']}); flagged in all: "
        f"{d['n_flagged']}, partial (one direction: two rotation DOF only): {d['n_partial']}; "
        "worse than rough "
        f"(> 0.05° or > 1 cm): {d['n_worse_than_rough']} ({d['n_degenerate_worse']} of them degenerate). "
        f"Time ratios in this run: seed in-process / direct = {seed_ms / direct_ms:.1f}x"
        + (
            f"; seed with a fresh bpy process per step = "
            f"{1e3 * fr['s_per_keyframe'] / direct_ms:.0f}x direct "
            f"({fr['s_per_step']:.1f} s per step; paper: 134 s per keyframe)"
            if fr["s_per_keyframe"]
            else ""
        )
        + f". Load average at start {load:.1f} on 2 cores (other jobs running): wall times are inflated; "
        "CPU is this process's CPU time (open3d raycasts use both cores)."
    )
    write_section(
        "refine",
        "Pose refinement on synthetic corridors (direct vs seed)",
        text,
        {
            "stats": stats,
            "fresh_process_seed": fresh,
            "load_average": load,
            "frames": {
                k: [{kk: vv for kk, vv in r.items() if kk not in ("T_rough",)} for r in v]
                for k, v in rows.items()
            },
        },
    )
    print(text)
