"""Pose refinement (``direct``) on the five real dev IFCs: keyframes rendered by the fast raycast engine at
camera poses placed inside each model (free space at eye height, horizontal view, see ``interior_poses``),
in two looks: ``as-is`` (the engine's Lambert grey shading, sensor noise, JPEG) and ``pale`` (the same
with its contrast cut to a fifth: walls of a few grey levels, as under soft light on pale paint). Rough
poses 2–5° / 0.1–0.3 m off. Per model: accuracy against the placed poses, flags vs frames that do not
show two Manhattan directions of BIM edges, share of visible BIM edges covered by a detected segment, and
the marginal time per keyframe (model loading and the Refiner's per-model set-up excluded), wall and CPU.

Until ``synth --preset walk`` exists, this is the real-model test world; the walk bench replaces it.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from bench.common import ROOT, write_section

DATA = ROOT.parent / "shared" / "data" / "ifc"
MODELS = ("duplex", "AC20-FZK-Haus", "House", "IfcOpenHouse_IFC4", "SmallModelIfc2x3")
LOOKS = ("as-is", "pale")
N_POSES = 12
CACHE = ROOT / "out" / "bench_refine_models"


def intrinsics():
    from bimloc_addon.camera import Intrinsics

    return Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)


def interior_poses(scene, n: int, seed: int = 0, height_m: float = 1.5, tries: int = 4000):
    """``n`` camera-to-world poses in the model's free space: a floor below (upward face), a ceiling or
    roof above within 6 m, walls all round within 25 m and none closer than 0.8 m; yaw random, pitch
    -8..+4°, roll ±2°; the view must hit the model on ≥ 97% of its pixels at a median depth ≥ 1.5 m."""
    from bimloc_addon.transforms import pose_from_yaw_pitch_roll

    rng = np.random.default_rng(seed)
    lo, hi = scene.vertices.min(0), scene.vertices.max(0)
    intr = intrinsics()
    out = []
    ring = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 12, endpoint=False)])
    for _ in range(tries):
        if len(out) >= n:
            break
        p = rng.uniform(lo + 0.3, hi - 0.3)
        t, f = scene.cast(p[None], np.array([[0.0, 0.0, -1.0]]))
        if not np.isfinite(t[0]) or abs(scene.face_normals[f[0], 2]) < 0.9:
            continue
        c = p - [0, 0, t[0] - height_m]
        up, _ = scene.cast(c[None], np.array([[0.0, 0.0, 1.0]]))
        if not np.isfinite(up[0]) or up[0] > 6.0 or up[0] < 0.3:
            continue
        tr, _ = scene.cast(np.repeat(c[None], len(ring), 0), ring)
        if not np.all(np.isfinite(tr)) or tr.max() > 25 or tr.min() < 0.8:
            continue
        T = pose_from_yaw_pitch_roll(c, rng.uniform(-np.pi, np.pi), np.radians(rng.uniform(-8, 4)),
                                     np.radians(rng.uniform(-2, 2)))
        view = scene.render(intr, T, outputs=())
        if view.hit.mean() < 0.97 or np.median(view.depth[view.hit]) < 1.5:
            continue
        out.append(T)
    return out


def perturb(T, rng):
    from bimloc_addon.transforms import make_pose, rotvec_to_matrix

    a = rng.normal(size=3)
    R = rotvec_to_matrix(a / np.linalg.norm(a) * np.radians(rng.uniform(2, 5))) @ T[:3, :3]
    d = rng.normal(size=3)
    return make_pose(R, T[:3, 3] + d / np.linalg.norm(d) * rng.uniform(0.1, 0.3))


def look(gray: np.ndarray, name: str, rng) -> np.ndarray:
    """Keyframe image of a shaded BIM view: sensor noise (σ 2 grey levels), slight blur, JPEG q 85;
    ``pale`` first cuts the contrast to a fifth around the mean (walls a few grey levels apart)."""
    import cv2

    g = gray.astype(np.float64)
    if name == "pale":
        g = 0.2 * (g - g.mean()) + 190.0
    g = cv2.GaussianBlur(g, (0, 0), 0.7) + rng.normal(0, 2.0, g.shape)
    img = np.clip(g + 0.5, 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


def two_directions(refiner, T) -> bool:
    """Whether the BIM view at T shows ≥ 150 px of visible feature edges along each of two Manhattan
    directions (else the frame is degenerate: one VP only, or blank)."""
    pe = refiner.visible_edges(T)
    if not len(pe):
        return False
    k = refiner.edge_axes[pe.edge_index]
    return sum(int((k == a).sum()) * refiner.edge_step_px >= 150 for a in range(3)) >= 2


def edge_coverage(refiner, segs, T, tol_px: float = 2.5) -> float | None:
    """Share of the visible BIM edge samples at the true pose within ``tol_px`` of a detected segment."""
    import cv2

    pe = refiner.visible_edges(T)
    if not len(pe):
        return None
    pin = refiner.pin
    ras = np.zeros((pin.height, pin.width), np.uint8)
    for x1, y1, x2, y2 in np.round(segs.px_pinhole).astype(np.int32):
        cv2.line(ras, (int(x1), int(y1)), (int(x2), int(y2)), 255, 1)
    dist = cv2.distanceTransform((ras == 0).astype(np.uint8), cv2.DIST_L2, 3)
    u = np.clip(np.round(pe.px[:, 0]).astype(int), 0, pin.width - 1)
    v = np.clip(np.round(pe.px[:, 1]).astype(int), 0, pin.height - 1)
    return float((dist[v, u] <= tol_px).mean())


def keyframes(name: str, scene, refiner):
    """Cached (T_gt, T_rough, {look: image}) per placed pose of a model."""
    import cv2

    from bimloc_addon.render.shade import shaded_image

    folder = CACHE / name
    meta = folder / "poses.json"
    if meta.is_file():
        recs = json.loads(meta.read_text())
        return [(np.array(r["gt"]), np.array(r["rough"]),
                 {lk: cv2.imread(str(folder / f"{i}_{lk}.png"), cv2.IMREAD_GRAYSCALE) for lk in LOOKS})
                for i, r in enumerate(recs)]
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    out, recs = [], []
    for i, T in enumerate(interior_poses(scene, N_POSES)):
        shaded = shaded_image(scene.render(refiner.pin, T, outputs=("normal",)))
        imgs = {lk: look(shaded, lk, rng) for lk in LOOKS}
        for lk, img in imgs.items():
            cv2.imwrite(str(folder / f"{i}_{lk}.png"), img)
        R = perturb(T, rng)
        recs.append({"gt": T.tolist(), "rough": R.tolist()})
        out.append((T, R, imgs))
    meta.write_text(json.dumps(recs))
    return out


def errors(gt, T):
    from bimloc_addon.transforms import rotation_error_rad

    return (float(np.degrees(rotation_error_rad(gt[:3, :3], T[:3, :3]))),
            float(np.linalg.norm(gt[:3, 3] - T[:3, 3])))


def model_path(name: str) -> Path:
    """A dev IFC by name, or ``large``: ``synth --preset large`` (34 storeys, >= 20,000 products)."""
    if name == "large":
        out = ROOT / "out" / "large"
        if not (out / "model.ifc").is_file():
            from bimloc_addon.synth.presets import generate

            generate("large", out, seed=0)
        return out / "model.ifc"
    return DATA / f"{name}.ifc"


def run_model(name: str, models: dict | None = None):
    from bimloc_addon.bim.model import load_model
    from bimloc_addon.vp.refine import Refiner

    model = load_model(model_path(name))
    t0, c0 = time.perf_counter(), time.process_time()
    refiner = Refiner.from_model(model, intrinsics())
    setup = (1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0))
    refiner.measure_agreement = False
    frames = keyframes(name, refiner.scene, refiner)
    rows = []
    for i, (T_gt, T_rough, imgs) in enumerate(frames):
        degenerate = not two_directions(refiner, T_gt)
        for lk, img in imgs.items():
            c0, w0 = time.process_time(), time.perf_counter()
            res = refiner.refine(img, T_rough)
            cpu, wall = 1e3 * (time.process_time() - c0), 1e3 * (time.perf_counter() - w0)
            r0, t0_ = errors(T_gt, T_rough)
            r1, t1 = errors(T_gt, res.T_refined)
            rows.append({"model": name, "frame": i, "look": lk, "degenerate": degenerate,
                         "flagged": res.flagged, "partial": res.partial, "reason": res.reason,
                         "n_segments": res.n_segments,
                         "coverage": edge_coverage(refiner, res.segments, T_gt),
                         "rot_before": r0, "rot_after": r1, "tr_before": t0_, "tr_after": t1,
                         "translation": res.stages.get("translation", {}).get("chosen"),
                         "wall_ms": wall, "cpu_ms": cpu, "ms": dict(res.ms)})
    return {"model": name, "triangles": int(len(refiner.scene.faces)), "setup_ms": setup, "rows": rows}


def summarise(rows):
    def pct(v, q):
        return float(np.percentile(v, q)) if len(v) else float("nan")

    nd = [r for r in rows if not r["degenerate"]]
    full = [r for r in nd if not r["flagged"] and not r["partial"]]
    worse = [r for r in rows
             if r["rot_after"] > r["rot_before"] + 0.05 or r["tr_after"] > r["tr_before"] + 0.01]
    cov = [r["coverage"] for r in rows if r["coverage"] is not None and not r["degenerate"]]
    return {
        "n": len(rows), "n_degenerate": len(rows) - len(nd), "n_flagged": sum(r["flagged"] for r in rows),
        "n_partial": sum(r["partial"] for r in rows), "full_pct": 100 * len(full) / max(len(nd), 1),
        "n_worse": len(worse),
        "rot_med": pct([r["rot_after"] for r in nd], 50), "rot_p90": pct([r["rot_after"] for r in nd], 90),
        "tr_med": pct([r["tr_after"] for r in nd], 50), "tr_p90": pct([r["tr_after"] for r in nd], 90),
        "rot_before_med": pct([r["rot_before"] for r in nd], 50),
        "tr_before_med": pct([r["tr_before"] for r in nd], 50),
        "coverage_med": pct(cov, 50),
        "wall_ms": pct([r["wall_ms"] for r in rows], 50), "cpu_ms": pct([r["cpu_ms"] for r in rows], 50),
        **{f"{s}_ms": pct([r["ms"].get(s + "_cpu", 0.0) for r in rows if s in r["ms"]], 50)
           for s in ("lines", "vps", "rotation", "translation")},
    }


def main(models=(*MODELS, "large")):
    load = os.getloadavg()
    results = [run_model(m) for m in models]
    lines = ["| model | look | triangles | keyframes | degenerate / flagged / partial | fully refined "
             "(non-degen.) | rot. median / p90 (°) | transl. median / p90 (cm) | worse than rough "
             "| edges covered | ms lines / VPs / rot. / transl. | ms per keyframe wall / CPU |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    stats = {}
    for res in results:
        for lk in (*LOOKS, "all"):
            rows = [r for r in res["rows"] if lk == "all" or r["look"] == lk]
            s = summarise(rows)
            stats[f"{res['model']}/{lk}"] = s
            lines.append(
                f"| {res['model']} | {lk} | {res['triangles']} | {s['n']} | {s['n_degenerate']} / "
                f"{s['n_flagged']} / {s['n_partial']} | {s['full_pct']:.0f}% | {s['rot_med']:.3f} / "
                f"{s['rot_p90']:.3f} | {100 * s['tr_med']:.1f} / {100 * s['tr_p90']:.1f} | {s['n_worse']} | "
                f"{100 * s['coverage_med']:.0f}% | {s['lines_ms']:.0f} / {s['vps_ms']:.0f} / "
                f"{s['rotation_ms']:.1f} / {s['translation_ms']:.0f} | {s['wall_ms']:.0f} / "
                f"{s['cpu_ms']:.0f} |")
    load_end = os.getloadavg()
    text = "\n".join(lines) + (
        f"\n\nKeyframes: {N_POSES} poses per model placed in free space inside it (eye height 1.5 m, floor "
        "below, ceiling above, walls all round; `interior_poses`), rendered by the fast raycast engine "
        "(640x480, f = 500 px, no distortion), grey Lambert shading + sensor noise σ 2 + JPEG q 85 "
        "('as-is') or the same with a fifth of the contrast ('pale'); no clutter, no as-built changes "
        "(the walk table below has them). Rough poses 2–5° / 0.1–0.3 m off. 'degenerate': the true view "
        "shows < 150 px of BIM edges along two Manhattan directions. Errors: median / p90 over the "
        "non-degenerate keyframes (flagged ones at their rough error). SmallModelIfc2x3 has no enclosed "
        "free space the placer accepts (0 keyframes; its walk is below). `large`: `synth --preset large` (34 "
        "storeys, ~10x duplex's triangles). Per-stage figures are CPU ms; "
        "'rot.' includes the keyframe's one visibility pass and the BIM check of the rotation. "
        f"Load average {load[0]:.1f} at start, {load_end[0]:.1f} at the end on 2 shared cores: judge "
        "time on CPU, not wall.")
    write_section("refine_models", "Refine on real models (fast-raycast keyframes inside the dev IFCs)",
                  text, {"stats": stats, "load_average": [load, load_end],
                         "setup_ms": {r["model"]: r["setup_ms"] for r in results},
                         "frames": [row for r in results for row in r["rows"]]})
    print(text)
    return results, stats, load, text


if __name__ == "__main__":
    import sys

    main(sys.argv[1:] or MODELS)
