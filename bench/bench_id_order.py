"""``bpy.data.objects.new`` in plain name order against ``operators.id_order.creation_order``, on every
Blender module this checkout has a virtual environment for (.venv: 5.0, .venv-313: 5.3, .venv-lts: 4.2).

Each measurement is a fresh process (``python -m bench.bench_id_order --worker ORDER N``) creating N
objects that share one mesh, named like Revit products (``IfcWall/Basic Wall:Generic - 200mm:000123``):
CPU microseconds per object, the least of 2 runs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

from bench.common import ROOT, write_section

VENVS = (".venv", ".venv-313", ".venv-lts")
SIZES = (20_000, 100_000)
ORDERS = ("name order", "creation_order")
PREFIX = "IfcWall/Basic Wall:Generic - 200mm:"


def worker(order: str, n: int) -> dict:
    import bpy

    from bimloc_addon.blender_bridge import blender_layer

    id_order = blender_layer().operators.id_order
    mesh = bpy.data.meshes.new("shared")
    names = [f"{PREFIX}{i:06d}" for i in range(n)]
    if order == "creation_order":
        sequence = id_order.creation_order(names, id_order.local_names(bpy.data.objects))
    else:
        sequence = sorted(range(n), key=lambda i: id_order.order_key(names[i]))
    c0 = time.process_time()
    for i in sequence:
        bpy.data.objects.new(names[i], mesh)
    cpu = time.process_time() - c0
    return {"blender": bpy.app.version_string, "us_per_object": cpu / n * 1e6}


def _run(python: str, order: str, n: int) -> dict:
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="bimloc-bench-"))
    out = subprocess.run([python, "-m", "bench.bench_id_order", "--worker", order, str(n)], cwd=ROOT,
                         capture_output=True, text=True, timeout=1800, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    rows, data = [], {"runs": []}
    for venv in VENVS:
        python = ROOT / venv / "bin" / "python"
        if not python.exists():
            print(f"  {venv}: not built, skipped", flush=True)
            continue
        for n in SIZES:
            best = {}
            for order in ORDERS:
                runs = [_run(str(python), order, n) for _ in range(2)]
                best[order] = min(r["us_per_object"] for r in runs)
                data["runs"].append({"venv": venv, "objects": n, "order": order, "runs": runs})
            version = runs[0]["blender"]
            rows.append(f"| {version} | {n:,} | {best['name order']:.1f} | {best['creation_order']:.1f} | "
                        f"{best['name order'] / best['creation_order']:.1f}x |")
            print("  " + rows[-1], flush=True)
    md = (
        "`bpy.data.objects.new` for N objects sharing one mesh, named like Revit products "
        f"(`{PREFIX}000123`), CPU microseconds per object (least of 2 fresh processes). "
        "**name order**: ascending, as the importer created them before; **creation_order**: "
        "`operators/id_order.py`, each insertion at the second ID of its 512-ID block.\n\n"
        "| Blender | objects | name order us | creation_order us | speed-up |\n|---|---|---|---|---|\n"
        + "\n".join(rows))
    write_section("id_order", "Creating many objects: Blender's name order", md, data)


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--worker":
        print(json.dumps(worker(sys.argv[2], int(sys.argv[3]))))
    else:
        main()
