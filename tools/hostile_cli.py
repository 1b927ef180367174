"""Hostile command-line cases (issue 14): every case runs ``python -m bimloc_addon …`` in a subprocess and
is classified as ok (exit 0), clean (non-zero, one ``bimloc <command>: error:`` line), traceback, signal
(segfault / killed), timeout, lie (exit 0 where an error was due, or NaN in a JSON output), lost (an input
file was overwritten or removed; it is restored for the next case) or refused (an error where a result was
due). The last line is the counts as JSON; exit 1 when any case is neither ok nor clean.

Usage: .venv/bin/python tools/hostile_cli.py [--only SUBSTRING] [--verbose]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
TUM = "".join(f"{t:.2f} {0.1 * t:.3f} 0 0 0 0 0 1\n" for t in range(1, 8))
INTR = '{"width": 640, "height": 480, "fx": 500, "fy": 500, "cx": 320, "cy": 240}'


def ply_header(n, props=("float x", "float y", "float z"), fmt="binary_little_endian"):
    return (
        f"ply\nformat {fmt} 1.0\nelement vertex {n}\n"
        + "".join(f"property {p}\n" for p in props)
        + "end_header\n"
    ).encode()


def build(d: Path) -> list[tuple[str, list[str], str]]:
    """(name, argv, expectation) with expectation 'error' (must fail cleanly) or 'ok'."""
    import numpy as np

    def w(name, data) -> str:
        (d / name).write_bytes(data if isinstance(data, bytes) else data.encode())
        return str(d / name)

    cases = []
    good_ply = ply_header(50) + np.random.default_rng(0).random((50, 3)).astype("<f4").tobytes()
    src = w("src.ply", good_ply)
    w("ref.txt", TUM)
    w("est.txt", TUM)
    k = w("K.json", INTR)
    # --- clouds (align --source) ---
    clouds = {
        "three_line.ply": b"ply\nformat ascii 1.0\ncomment\n",
        "normal_y_only.pcd": b"VERSION .7\nFIELDS x y z normal_y\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        b"WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3 0\n4 5 6 1\n",
        "truncated.ply": ply_header(100) + good_ply[len(ply_header(50)) :],
        "huge.ply": ply_header(400_000_000) + b"\0" * 12,
        "ascii_short.ply": ply_header(10, fmt="ascii") + b"1 2 3\n4 5 6\n",
        "no_count.ply": b"ply\nformat binary_little_endian 1.0\nelement vertex\nproperty float x\n"
        b"end_header\n",
        "bad_type.ply": ply_header(1, ("floaty x", "float y", "float z")) + b"\0" * 12,
        "repeat_prop.ply": ply_header(1, ("float x", "float x", "float z")) + b"\0" * 12,
        "no_z.ply": ply_header(1, ("float x", "float y")) + b"\0" * 8,
        "nan.ply": ply_header(1, fmt="ascii") + b"nan 1 2\n",
        "garbage.pcd": os.urandom(300),
        "huge.pcd": b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 400000000\n"
        b"HEIGHT 1\nPOINTS 400000000\nDATA binary\n" + b"\0" * 12,
        "badutf8.xyz": b"1 2 3\n\xff\xfe 4 5\n",
        "neg_count.ply": ply_header(-5) + b"\0" * 12,
    }
    for name, data in clouds.items():
        cases.append(
            (
                f"align-source-{name}",
                ["align", "--source", w(name, data), "--target", src, "--icp", "--out", str(d / "T.json")],
                "error",
            )
        )
    cases.append(
        (
            "align-voxel-zero",
            ["align", "--source", src, "--target", src, "--icp", "--voxels", "0", "--out", str(d / "T.json")],
            "error",
        )
    )
    cases.append(
        ("align-out-is-source", ["align", "--source", src, "--target", src, "--icp", "--out", src], "error")
    )
    # --- intrinsics ---
    intr = {
        "badutf8.json": b'{"width": 640, "height": 480, "fx": 500, "fy": 500, "cx": 3\xff20, "cy": 240}',
        "fx_1e400.json": INTR.replace('"fx": 500', '"fx": 1e400'),
        "fx_nan.json": INTR.replace('"fx": 500', '"fx": NaN'),
        "cx_inf.json": INTR.replace('"cx": 320', '"cx": Infinity'),
        "width_huge.json": INTR.replace('"width": 640', '"width": 1' + "0" * 400),
        "width_list.json": INTR.replace('"width": 640', '"width": [640]'),
        "fx_str.json": INTR.replace('"fx": 500', '"fx": "abc"'),
        "coeffs_str.json": INTR[:-1] + ', "distortion": {"model": "opencv", "coeffs": ["a"]}}',
        "coeffs_nan.json": INTR[:-1] + ', "distortion": {"model": "opencv", "coeffs": [NaN, 0, 0, 0, 0]}}',
        "bad.yaml": "camera_matrix: [1, 2\nfoo: : :\n",
        "notmap.yaml": "%YAML:1.0\n- 1\n- 2\n",
        "yaml_nan.yaml": "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
        "  data: [.nan, 0, 320, 0, 500, 240, 0, 0, 1]\n",
        "badutf8.yaml": b"image_width: 640\n\xff\xfe\n",
        "width_neg.json": INTR.replace('"width": 640', '"width": -640'),
    }
    for name, data in intr.items():
        cases.append(
            (f"camera-info-{name}", ["camera-info", w(name, data), "--out", str(d / "Kout.json")], "error")
        )
    ro = d / "readonly"
    ro.mkdir()
    os.chmod(ro, 0o555)
    if os.geteuid() != 0:  # root writes into read-only folders
        cases.append(("camera-info-out-readonly", ["camera-info", k, "--out", str(ro / "K.json")], "error"))
    cases.append(
        ("camera-info-out-under-file", ["camera-info", k, "--out", str(Path(k) / "K.json")], "error")
    )
    cases.append(("camera-info-out-dir", ["camera-info", k, "--out", str(d)], "error"))
    cases.append(("camera-info-out-is-input", ["camera-info", k, "--out", k], "error"))
    # --- evaluate ---
    cases.append(
        (
            "evaluate-one-pair",
            [
                "evaluate",
                "--ref",
                w("r1.txt", "1.0 0 0 0 0 0 0 1\n"),
                "--est",
                w("e1.txt", "1.0 0 0 0 0 0 0 1\n"),
                "--out",
                str(d / "R.json"),
            ],
            "nan-free",
        )
    )
    cases.append(
        (
            "evaluate-out-is-ref",
            [
                "evaluate",
                "--ref",
                str(d / "ref.txt"),
                "--est",
                str(d / "est.txt"),
                "--out",
                str(d / "ref.txt"),
            ],
            "error",
        )
    )
    cases.append(
        (
            "evaluate-badutf8",
            [
                "evaluate",
                "--ref",
                w("bu.txt", b"1 0 0 0 0 0 0 1\n\xff 1\n"),
                "--est",
                str(d / "est.txt"),
                "--out",
                str(d / "R.json"),
            ],
            "error",
        )
    )
    dup = TUM + "7.00 0.7 0 0 0 0 0 1\n"
    cases.append(
        (
            "evaluate-duplicate-stamps",
            ["evaluate", "--ref", w("dup.txt", dup), "--est", str(d / "est.txt"), "--out", str(d / "R.json")],
            "ok",
        )
    )
    cases.append(
        (
            "evaluate-1e400",
            [
                "evaluate",
                "--ref",
                w("big.txt", TUM.replace("0.100", "1e400")),
                "--est",
                str(d / "est.txt"),
                "--out",
                str(d / "R.json"),
            ],
            "error",
        )
    )
    # --- detections (place-objects) ---
    cam = w("cam.json", INTR[:-1] + ', "position": [0, 0, 3], "pitch_deg": -45}')
    coco = {
        "images": [{"id": 1, "width": 640, "height": 480}],
        "annotations": [{"image_id": 1, "bbox": [100, 100, 50, 80], "category_id": 1}],
    }
    coco_cases = {
        "coco_1e400.json": json.dumps(coco).replace("100, 100", "1e400, 100"),
        "coco_nan.json": json.dumps(coco).replace("100, 100", "NaN, 100"),
        "coco_bbox_str.json": json.dumps(coco).replace("[100, 100, 50, 80]", '"box"'),
        "coco_huge_id.json": json.dumps(coco).replace('"image_id": 1', '"image_id": 1' + "0" * 400),
        "coco_track_str.json": json.dumps(coco).replace(
            '"category_id": 1', '"category_id": 1, "track_id": "x"'
        ),
        "coco_score_list.json": json.dumps(coco).replace(
            '"category_id": 1', '"category_id": 1, "score": [1]'
        ),
        "coco_ts_nan.json": json.dumps(coco).replace('"height": 480', '"height": 480, "timestamp": NaN'),
        "coco_badutf8.json": json.dumps(coco).encode().replace(b"bbox", b"bb\xffox"),
        "mot_nan.txt": "1,1,nan,100,50,80,1,-1,-1,-1\n",
        "mot_1e400.txt": "1,1,1e400,100,50,80,1,-1,-1,-1\n",
        "mot_huge_frame.txt": "1" + "0" * 400 + ",1,100,100,50,80,1,-1,-1,-1\n",
        "mot_badutf8.txt": b"1,1,100,100,50,80,1,-1,-1,-1\n\xff\n",
    }
    for name, data in coco_cases.items():
        cases.append(
            (
                f"place-objects-{name}",
                ["place-objects", "--camera", cam, "--detections", w(name, data), "--out", str(d / "O.csv")],
                "error",
            )
        )
    det = w("det.json", json.dumps(coco))
    cases.append(
        (
            "place-objects-out-is-detections",
            ["place-objects", "--camera", cam, "--detections", det, "--out", det],
            "error",
        )
    )
    cases.append(
        (
            "place-objects-camera-nan",
            [
                "place-objects",
                "--camera",
                w("camnan.json", INTR[:-1] + ', "position": [NaN, 0, 3]}'),
                "--detections",
                w("det2.json", json.dumps(coco)),
                "--out",
                str(d / "O.csv"),
            ],
            "error",
        )
    )
    # --- IFC ---
    from bimloc_addon.bim.sample_ifc import write_sample_ifc

    ifc = d / "sample.ifc"
    write_sample_ifc(ifc)
    text = ifc.read_text()
    unit = w("unit.ifc", text.replace(".METRE.", ".FURLONG.", 1))
    cases.append(("bim-map-unknown-unit", ["bim-map", unit, "--out", str(d / "m1.ply")], "error"))
    cases.append(
        (
            "bim-map-half",
            ["bim-map", w("half.ifc", text[: len(text) // 2]), "--out", str(d / "m2.ply")],
            "error",
        )
    )
    cases.append(("bim-map-out-pcd", ["bim-map", str(ifc), "--out", str(d / "map.pcd")], "error"))
    cases.append(("bim-map-out-is-input", ["bim-map", str(ifc), "--out", str(ifc)], "error"))
    # --- more commands: outputs onto inputs, bad numbers, bad intrinsics ---
    cases.append(
        (
            "refine-out-is-poses",
            [
                "refine",
                "--model",
                str(ifc),
                "--frames",
                str(d),
                "--poses",
                str(d / "ref.txt"),
                "--intrinsics",
                k,
                "--out",
                str(d / "ref.txt"),
            ],
            "error",
        )
    )
    cases.append(
        (
            "render-keyframes-bad-yaml",
            [
                "render-keyframes",
                "--model",
                str(ifc),
                "--poses",
                str(d / "ref.txt"),
                "--intrinsics",
                str(d / "bad.yaml"),
                "--out",
                str(d / "kf"),
            ],
            "error",
        )
    )
    cases.append(
        (
            "localize-lidar-bad-map",
            [
                "localize-lidar",
                "--map",
                str(d / "repeat_prop.ply"),
                "--scans",
                str(d),
                "--global-init",
                "--out",
                str(d / "L.txt"),
            ],
            "error",
        )
    )
    cases.append(
        (
            "align-trajectory-out-is-trajectory",
            [
                "align",
                "--source",
                src,
                "--target",
                src,
                "--icp",
                "--trajectory",
                str(d / "est.txt"),
                "--trajectory-out",
                str(d / "est.txt"),
                "--out",
                str(d / "T2.json"),
            ],
            "error",
        )
    )
    cases.append(
        (
            "evaluate-delta-nan",
            [
                "evaluate",
                "--ref",
                str(d / "ref.txt"),
                "--est",
                str(d / "est.txt"),
                "--delta",
                "nan",
                "--out",
                str(d / "R2.json"),
            ],
            "error",
        )
    )
    cases.append(
        ("bim-map-density-zero", ["bim-map", str(ifc), "--density", "0", "--out", str(d / "m3.ply")], "error")
    )
    # --- project ---
    proj = w(
        "p.toml",
        '[project]\nname = "p"\nout = "pout"\n[[step]]\nrun = "camera-info"\n'
        f'file = "{k}"\nout = "../../escape.json"\n',
    )
    cases.append(("run-out-escapes", ["run", proj], "error"))
    proj2 = w(
        "p2.toml",
        '[project]\nname = "p2"\nout = "pout2"\n[[step]]\nrun = "camera-info"\n'
        f'file = "{k}"\nout = "K.json"\n[[step]]\nrun = "camera-info"\nfile = "{k}"\nout = "K.json"\n',
    )
    cases.append(("run-out-duplicate", ["run", proj2], "error"))
    return cases


def classify(proc, expect, argv) -> str:
    if proc.returncode < 0:
        return "signal"
    err = proc.stderr
    if "Traceback (most recent call last)" in err:
        return "traceback"
    if proc.returncode == 0:
        if expect == "error":
            return "lie"
        if expect == "nan-free":
            out = argv[argv.index("--out") + 1]
            txt = Path(out).read_text() if Path(out).exists() else ""
            return "lie" if ("NaN" in txt or "Infinity" in txt) else "ok"
        return "ok"
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    if expect == "ok":
        return "refused"
    return "clean" if lines and lines[-1].startswith("bimloc ") and ": error: " in lines[-1] else "unclear"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", default="")
    ap.add_argument("--verbose", action="store_true")
    a = ap.parse_args()
    counts: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        cases = [c for c in build(Path(tmp)) if a.only in c[0]]
        inputs = {p: p.read_bytes() for p in Path(tmp).rglob("*") if p.is_file()}
        for name, argv, expect in cases:
            try:
                proc = subprocess.run(
                    [sys.executable, "-m", "bimloc_addon", *argv],
                    cwd=ROOT,
                    capture_output=True,
                    text=True,
                    timeout=180,  # a loaded machine makes imports slow; a real stall is far longer
                )
                kind = classify(proc, expect, argv)
            except subprocess.TimeoutExpired:
                proc, kind = None, "timeout"
            changed = [p for p, data in inputs.items() if not p.is_file() or p.read_bytes() != data]
            if changed and kind not in ("signal", "traceback"):
                kind = "lost"  # an input file was overwritten or removed
            for p in changed:  # restored, so that the next cases start from the same files
                p.write_bytes(inputs[p])
            counts[kind] = counts.get(kind, 0) + 1
            tail = "" if proc is None else (proc.stderr.strip().splitlines() or [""])[-1][:200]
            print(
                f"{kind:9s} {name}: {tail}"
                if a.verbose or kind not in ("clean", "ok")
                else f"{kind:9s} {name}"
            )
        os.chmod(Path(tmp) / "readonly", 0o755)
    print(json.dumps({"cases": sum(counts.values()), **counts}))
    return (
        1
        if any(counts.get(k) for k in ("traceback", "signal", "timeout", "lie", "lost", "unclear", "refused"))
        else 0
    )


if __name__ == "__main__":
    sys.exit(main())
