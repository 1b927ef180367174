"""Object placement on the synthetic CCTV scene (lens distortion): an error table like the digital-twin
paper's Table 2, mapping latency with 50 detections, end-to-end frames per second (HOG and file boxes).

The scene is ``synth --preset cctv`` when that preset exists, else the geometric CCTV scene
(bimloc_addon.mapping.geometric_scene: same camera, boxes of projected cylinders with 0.5 px noise); the
output names which.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.common import write_section
from bimloc_addon.blender_bridge import blender_tools
from bimloc_addon.formats.detections import FrameDetections
from bimloc_addon.mapping.evaluate import evaluate_scene, table_markdown
from bimloc_addon.mapping.pipeline import ObjectPlacer
from bimloc_addon.mapping.place import ObjectMapper, footprint_boxes
from bimloc_addon.transforms import pose_from_yaw_pitch_roll, yaw_pitch_roll_from_rotation


def make_scene(out: Path) -> str:
    reuse = os.environ.get("BENCH_MAPPING_SCENE")  # a folder a previous run of the synth preset wrote
    if reuse:
        shutil.copytree(reuse, out, dirs_exist_ok=True)
        return f"synth --preset cctv (reused from {reuse})"
    try:
        import bimloc_addon.synth.cctv  # noqa: F401  (the preset exists)
        from bimloc_addon.synth.presets import generate
    except ImportError:
        from bimloc_addon.mapping.geometric_scene import write_geometric_cctv

        write_geometric_cctv(out)
        return "geometric CCTV scene (the synth cctv preset is not available yet)"
    generate("cctv", out, seed=0, small=False, engine="workbench", render_views=blender_tools().render_views)
    return "synth --preset cctv --seed 0"


def latencies(mapper: ObjectMapper, n: int = 50, repeat: int = 301) -> dict:
    """Per-frame times (ms) of placing and of the placer step (place + track) for ``n`` people."""
    rng = np.random.default_rng(1)
    xy = np.column_stack([rng.uniform(3.0, 7.0, n), rng.uniform(-1.2, 1.2, n)])
    boxes = footprint_boxes(mapper.intr, mapper.T_wc, xy, 0.0, mapper.footprints["person"])
    classes = ["person"] * n
    out = {}
    for name, fn in (
        ("place", lambda k: mapper.place(boxes, classes)),
        (
            "step",
            lambda k, p=ObjectPlacer(mapper): p.step(
                FrameDetections(k, boxes, classes, None, None, k * 0.04)
            ),
        ),
    ):
        fn(0)
        ts, cpu = [], []
        for k in range(1, repeat + 1):
            t0, c0 = time.perf_counter(), time.process_time()
            fn(k)
            ts.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        out[name] = {
            "median_ms": 1e3 * float(np.median(ts)),
            "min_ms": 1e3 * float(np.min(ts)),
            "cpu_median_ms": 1e3 * float(np.median(cpu)),
            "load_1min": os.getloadavg()[0],
        }
    return out


def throughput(folder: Path, dets, mapper: ObjectMapper, max_frames: int = 30) -> dict:
    """Frames per second of the live loop (read frame, detect or look up boxes, place, track)."""
    from bimloc_addon.mapping.detectors import HogPeopleDetector
    from bimloc_addon.mapping.frames import open_frames
    from bimloc_addon.mapping.session import LiveSession

    frames_dir = folder / "frames"
    if not frames_dir.is_dir():  # the geometric scene has no images: 1920x1080 noise frames
        import cv2

        frames_dir.mkdir()
        rng = np.random.default_rng(0)
        for k in range(max_frames):
            cv2.imwrite(
                str(frames_dir / f"{k:06d}.png"), rng.integers(0, 255, (1080, 1920, 3), dtype=np.uint8)
            )
    out = {}
    for name, detector in (("file detections", None), ("HOG", HogPeopleDetector())):
        session = LiveSession(ObjectPlacer(mapper), open_frames(frames_dir), dets, detector)
        t0 = time.perf_counter()
        n = boxes = 0
        while n < max_frames and (r := session.step()) is not None:
            n += 1
            boxes += len(r.rows)
        out[name] = {"fps": n / (time.perf_counter() - t0), "frames": n, "placed": boxes}
    return out


def main():
    folder = Path(tempfile.mkdtemp(prefix="bimloc-bench-mapping-"))
    source = make_scene(folder)
    ev = evaluate_scene(folder)
    intr, T, tables, chosen = ev["intrinsics"], ev["T_wc"], ev["tables"], ev["chosen"]
    # A mis-calibrated camera: pitch 0.5 deg too shallow and 2 cm too high; the surveyed points correct it.
    yaw, pitch, roll = yaw_pitch_roll_from_rotation(T[:3, :3])
    T_bad = pose_from_yaw_pitch_roll(T[:3, 3] + [0.0, 0.0, 0.02], yaw, pitch + math.radians(0.5), roll)
    bad = evaluate_scene(folder, T_bad)
    lat = latencies(ev["mapper"])
    fps = throughput(folder, ev["detections"], ev["mapper"])
    total = tables["ours, no correction"]["total"]
    lo, hi = ev["edges_m"]
    md = [
        f"Scene: {source}; {intr.width}x{intr.height}, HFOV 47°, camera {T[2, 3]:.2f} m high, distortion "
        f"{intr.model} {list(intr.coeffs)}; floor: {ev['floor']}. Mean and std of the absolute error "
        f"along BIM X and Y (the paper's X and Z), metres; zones by distance thirds (< {lo:.2f} m, "
        f"< {hi:.2f} m, beyond). "
        "'paper': pinhole virtual camera, box bottom centre on the floor; 'ours': real distortion, "
        "class footprint, projected-cylinder fit. Linear regression: fitted on even frames, scored on odd.",
        "",
        table_markdown(tables),
        "",
        f"Goal, total mean error ≤ 0.02 m on both axes without a fitted regression: "
        f"**{total['mean_x']:.4f} m X, {total['mean_y']:.4f} m Y** (paper, after regression: 0.04 m X, "
        f"0.07 m Z).",
        "",
    ]
    if chosen:
        md += [
            f"Correction chosen on the surveyed floor points: {chosen['model']} (cross-validated mean error: "
            + ", ".join(f"{k} {v:.4f} m" for k, v in chosen["cv_error_m"].items())
            + ").",
            "",
        ]
    bad_rows = {k: v for k, v in bad["tables"].items() if k.startswith(("ours", "paper + linear"))}
    bc = bad["chosen"]
    md += [
        "Mis-calibrated camera (pitch 0.5° too shallow, 2 cm too high), same detections: the correction "
        f"chosen on the 28 surveyed floor points is **{bc['model']}** (cross-validated mean error: "
        + ", ".join(f"{k} {v:.4f} m" for k, v in bc["cv_error_m"].items())
        + ").",
        "",
        table_markdown(bad_rows),
        "",
    ]
    md += [
        f"Timings per frame; wall clock with the machine's 1-minute load at {lat['place']['load_1min']:.1f} "
        f"on {os.cpu_count()} cores (other jobs running), and the CPU time this process used.",
        "",
        "| timing | wall median | wall min | CPU median |",
        "|---|---|---|---|",
        f"| mapping latency, 50 detections (ObjectMapper.place; paper 84 ms) | "
        f"{lat['place']['median_ms']:.3f} ms | {lat['place']['min_ms']:.3f} ms | "
        f"{lat['place']['cpu_median_ms']:.3f} ms |",
        f"| placer step, 50 detections (place + track) | {lat['step']['median_ms']:.3f} ms | "
        f"{lat['step']['min_ms']:.3f} ms | {lat['step']['cpu_median_ms']:.3f} ms |",
        "",
        "| end to end (read 1920x1080 frame, boxes, place, track) | fps | frames | positions |",
        "|---|---|---|---|",
    ]
    md += [f"| {k} | {v['fps']:.1f} | {v['frames']} | {v['placed']} |" for k, v in fps.items()]
    write_section(
        "mapping",
        "Objects from a fixed camera into the BIM",
        "\n".join(md),
        {
            "source": source,
            "tables": tables,
            "linear_fits": ev["linear_fits"],
            "chosen": chosen,
            "miscalibrated": {"tables": bad["tables"], "chosen": bc, "linear_fits": bad["linear_fits"]},
            "latency": lat,
            "throughput": fps,
        },
    )
    print("\n".join(md))


if __name__ == "__main__":
    main()
