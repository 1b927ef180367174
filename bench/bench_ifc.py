"""IFC import into Blender vs ifcopenshell's geometry iterator alone, and map sampling throughput.

Each measurement runs in its own process (``python -m bench.bench_ifc --worker MODE FILE``) so that its
peak memory (ru_maxrss above the process's level once its libraries are imported) is its own.
The large model: the synth helper's ``--preset large`` when it exists, otherwise a grid of rooms written
here with ifcopenshell (walls, slabs, columns sharing one mapped representation; >= 20,000 elements).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import ROOT, write_section

SHARED_IFC = ROOT.parent / "shared" / "data" / "ifc"
LARGE_MIN_ELEMENTS = 20_000


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def worker(mode: str, path: str) -> dict:
    """One measurement in this process: {"seconds", "peak_mb", ...}."""
    import ifcopenshell
    import ifcopenshell.geom
    import numpy as np  # noqa: F401

    from bimloc_addon.bim import model as bim_model

    extra = {}
    if mode in ("import", "import_merged"):
        import bpy

        from bimloc_addon.blender_bridge import blender_layer

        session_cls = blender_layer().operators.import_ifc.ImportSession
        scene = bpy.data.scenes.new("bench")
        base = _rss_mb()
        t0 = time.perf_counter()
        report = session_cls(scene, path, merge_per_storey=mode == "import_merged").run()
        seconds = time.perf_counter() - t0
        extra = {
            "objects": report["objects_created"],
            "meshes": report["meshes"],
            "failures": len(report["failures"]),
            "products_with_body": report["products_with_body"],
            "stages_s": report["timings_s"],
        }
    elif mode == "iterator":
        base = _rss_mb()
        t0 = time.perf_counter()
        f = ifcopenshell.open(path)  # opening counts: no importer can skip it
        t_open = time.perf_counter() - t0
        bim_model.repair_derived_placeholders(f, path)  # so House.ifc's iterator does the same work
        products = [
            p
            for p in f.by_type("IfcProduct")
            if bim_model.has_body(p) and not any(p.is_a(c) for c in bim_model.DEFAULT_EXCLUDE)
        ]
        t0 = time.perf_counter()  # the repair and the product list are not the iterator's time
        settings = ifcopenshell.geom.settings()
        settings.set("use-world-coords", False)
        settings.set("weld-vertices", True)
        it = ifcopenshell.geom.iterator(settings, f, multiprocessing.cpu_count(), include=products)
        n = 0
        if it.initialize():
            while True:
                it.get()
                n += 1
                if not it.next():
                    break
        seconds = t_open + time.perf_counter() - t0
        extra = {"shapes": n, "open_s": t_open}
    elif mode == "map":
        from bimloc_addon.bim.sampling import DEFAULT_DENSITY_PTS_PER_M2, build_map

        model = bim_model.load_model(path)
        build_map(model, density_pts_per_m2=1.0)  # warm-up: open3d import, BVH code paths
        base = _rss_mb()
        t0 = time.perf_counter()
        m = build_map(model, density_pts_per_m2=DEFAULT_DENSITY_PTS_PER_M2)
        seconds = time.perf_counter() - t0
        t1 = time.perf_counter()
        m_all = build_map(model, density_pts_per_m2=DEFAULT_DENSITY_PTS_PER_M2, drop_hidden=False)
        extra = {
            "points": len(m.points),
            "points_per_s": len(m.points) / seconds,
            "points_no_hidden_removal": len(m_all.points),
            "points_per_s_no_hidden_removal": len(m_all.points) / (time.perf_counter() - t1),
        }
    else:
        raise SystemExit(f"unknown mode {mode}")
    return {"seconds": seconds, "peak_mb": max(0.0, _rss_mb() - base), **extra}


def _run_worker(mode: str, path: Path, timeout_s: float = 1800) -> dict:
    env = dict(os.environ, BLENDER_USER_RESOURCES=tempfile.mkdtemp(prefix="bimloc-bench-"))
    out = subprocess.run(
        [sys.executable, "-m", "bench.bench_ifc", "--worker", mode, str(path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        env=env,
    )
    if out.returncode != 0:
        raise RuntimeError(f"worker {mode} {path.name} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def write_grid_ifc(path: Path, rooms_x: int, rooms_y: int, storeys: int) -> int:
    """A grid of 4 m × 4 m rooms per storey: two walls and a slab per room, each with its own body, and a
    column per room corner (all columns map ONE representation, as typed products do). Returns the
    number of elements. Written with ifcopenshell entity constructors (the api is slow for 20k products)."""
    import ifcopenshell
    import ifcopenshell.api
    import ifcopenshell.guid

    f = ifcopenshell.api.run("project.create_file", version="IFC4")
    project = ifcopenshell.api.run("root.create_entity", f, ifc_class="IfcProject", name="Grid")
    ifcopenshell.api.run(
        "unit.assign_unit", f, units=[ifcopenshell.api.run("unit.add_si_unit", f, unit_type="LENGTHUNIT")]
    )
    model = ifcopenshell.api.run("context.add_context", f, context_type="Model")
    body = ifcopenshell.api.run(
        "context.add_context",
        f,
        context_type="Model",
        context_identifier="Body",
        target_view="MODEL_VIEW",
        parent=model,
    )
    z_axis, x_axis = f.createIfcDirection([0.0, 0.0, 1.0]), f.createIfcDirection([1.0, 0.0, 0.0])

    def placement(x, y, z, rel=None):
        return f.createIfcLocalPlacement(
            rel, f.createIfcAxis2Placement3D(f.createIfcCartesianPoint([x, y, z]), z_axis, x_axis)
        )

    def box(dx, dy, dz):
        profile = f.createIfcRectangleProfileDef(
            "AREA",
            None,
            f.createIfcAxis2Placement2D(f.createIfcCartesianPoint([dx / 2, dy / 2]), None),
            dx,
            dy,
        )
        solid = f.createIfcExtrudedAreaSolid(
            profile,
            f.createIfcAxis2Placement3D(f.createIfcCartesianPoint([0.0, 0.0, 0.0]), None, None),
            z_axis,
            dz,
        )
        return f.createIfcShapeRepresentation(body, "Body", "SweptSolid", [solid])

    site = f.createIfcSite(ifcopenshell.guid.new(), None, "Site", None, None, placement(0, 0, 0))
    building = f.createIfcBuilding(
        ifcopenshell.guid.new(), None, "Building", None, None, placement(0, 0, 0, site.ObjectPlacement)
    )
    f.createIfcRelAggregates(ifcopenshell.guid.new(), None, None, None, project, [site])
    f.createIfcRelAggregates(ifcopenshell.guid.new(), None, None, None, site, [building])
    column_map = f.createIfcRepresentationMap(
        f.createIfcAxis2Placement3D(f.createIfcCartesianPoint([0.0, 0.0, 0.0]), None, None),
        box(0.3, 0.3, 3.0),
    )
    n, storey_list = 0, []
    for s in range(storeys):
        storey = f.createIfcBuildingStorey(
            ifcopenshell.guid.new(),
            None,
            f"Level {s}",
            None,
            None,
            placement(0, 0, 3.2 * s, building.ObjectPlacement),
            None,
            None,
            "ELEMENT",
            3.2 * s,
        )
        storey_list.append(storey)
        contained = []
        for i in range(rooms_x):
            for j in range(rooms_y):
                x, y = 4.0 * i, 4.0 * j
                items = [  # each with its own representation, as exporters write walls and slabs
                    ("IfcWall", box(4.0, 0.2, 3.0), (x, y, 0.2)),
                    ("IfcWall", box(0.2, 4.0, 3.0), (x, y, 0.2)),
                    ("IfcSlab", box(4.0, 4.0, 0.2), (x, y, 0.0)),
                ]
                for cls, rep, (px, py, pz) in items:
                    shape = f.createIfcProductDefinitionShape(None, None, [rep])
                    contained.append(
                        f.create_entity(
                            cls,
                            GlobalId=ifcopenshell.guid.new(),
                            Name=f"{cls[3:]} {n}",
                            ObjectPlacement=placement(px, py, pz, storey.ObjectPlacement),
                            Representation=shape,
                        )
                    )
                    n += 1
                mapped = f.createIfcMappedItem(
                    column_map,
                    f.createIfcCartesianTransformationOperator3D(
                        None, None, f.createIfcCartesianPoint([0.0, 0.0, 0.0]), None, None
                    ),
                )
                shape = f.createIfcProductDefinitionShape(
                    None,
                    None,
                    [f.createIfcShapeRepresentation(body, "Body", "MappedRepresentation", [mapped])],
                )
                contained.append(
                    f.createIfcColumn(
                        ifcopenshell.guid.new(),
                        None,
                        f"Column {n}",
                        None,
                        None,
                        placement(x, y, 0.2, storey.ObjectPlacement),
                        shape,
                    )
                )
                n += 1
        f.createIfcRelContainedInSpatialStructure(
            ifcopenshell.guid.new(), None, None, None, contained, storey
        )
    f.createIfcRelAggregates(ifcopenshell.guid.new(), None, None, None, building, storey_list)
    f.write(str(path))
    return n


def large_model(tmp: Path) -> tuple[Path, str]:
    """(path, how it was made) of a model with at least LARGE_MIN_ELEMENTS elements."""
    try:
        from bimloc_addon.synth.cli import generate

        generate("large", tmp / "large")
        path = next((tmp / "large").glob("*.ifc"))
        return path, "synth --preset large"
    except Exception as exc:  # the preset is not there (yet): write our own grid
        note = f"synth --preset large unavailable ({type(exc).__name__}); grid written by bench_ifc"
    path = tmp / "grid.ifc"
    n = write_grid_ifc(path, rooms_x=50, rooms_y=25, storeys=4)  # 4 elements per room -> 20,000
    return path, f"{note}: {n} elements (walls, slabs, mapped columns), 4 storeys"


def main():
    tmp = Path(tempfile.mkdtemp(prefix="bimloc-bench-ifc-"))
    files = [(p, "shared data") for p in sorted(SHARED_IFC.glob("*.ifc"))] if SHARED_IFC.is_dir() else []
    files.append(large_model(tmp))
    rows, merged_rows, data = [], [], {"files": {}}
    for path, origin in files:
        print(f"  {path.name} ({origin})", flush=True)
        it = _run_worker("iterator", path)
        imp = _run_worker("import", path)
        ratio = imp["seconds"] / it["seconds"]
        data["files"][path.name] = {"origin": origin, "iterator": it, "import": imp, "ratio": ratio}
        if imp["objects"] >= LARGE_MIN_ELEMENTS:
            merged = _run_worker("import_merged", path)
            data["files"][path.name]["import_merged"] = merged
            merged_rows.append(
                f"| {path.name} | {merged['objects']} | {it['seconds']:.2f} | "
                f"{merged['seconds']:.2f} | {merged['seconds'] / it['seconds']:.2f} | "
                f"{merged['peak_mb']:.0f} |"
            )
        rows.append(
            f"| {path.name} | {imp['products_with_body']} | {imp['objects']} | {imp['meshes']} | "
            f"{imp['failures']} | {it['seconds']:.2f} | {imp['seconds']:.2f} | {ratio:.2f} | "
            f"{it['peak_mb']:.0f} | {imp['peak_mb']:.0f} |"
        )
    map_rows = []
    for path, _ in files:
        if path.name not in ("duplex.ifc", "AC20-FZK-Haus.ifc") and path.parent == SHARED_IFC:
            continue
        m = _run_worker("map", path)
        data["files"][path.name]["map"] = m
        map_rows.append(
            f"| {path.name} | {m['points']} | {m['seconds']:.2f} | {m['points_per_s']:,.0f} | "
            f"{m['points_per_s_no_hidden_removal']:,.0f} |"
        )
    md = (
        "Import = `ImportSession.run()` into a new scene (open, repair, triangulate, build meshes/objects, "
        "link), bpy already imported. Iterator = ifcopenshell.geom.iterator alone over the same products "
        "with the same settings and threads (local coordinates, welded vertices), including opening the "
        "file; the in-memory repair (House.ifc) and the product list are done but not counted. Peak = "
        "ru_maxrss above the process's level before the work (MB). Goal: import <= 1.5x the iterator.\n\n"
        "| file | body products | objects | meshes | failed | iterator s | import s | ratio | "
        "iterator peak MB | import peak MB |\n|---|---|---|---|---|---|---|---|---|---|\n"
        + "\n".join(rows)
        + "\n\nMap sampling (`build_map`, default 100 points/m², model already loaded, storey by storey, "
        "hidden-face removal by raycasting):\n\n| file | points | seconds | points/s | "
        "points/s without hidden-face removal |\n|---|---|---|---|---|\n"
        + "\n".join(map_rows)
        + "\n\nLarge models with merge per storey (one object per storey, `ifc_element` face attribute):"
        "\n\n| file | objects | iterator s | import s | ratio | import peak MB |\n|---|---|---|---|---|---|\n"
        + "\n".join(merged_rows)
        + f"\n\nLarge model: {files[-1][1]}."
    )
    write_section("ifc", "IFC import and BIM map sampling", md, data)


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--worker":
        print(json.dumps(worker(sys.argv[2], sys.argv[3])))
    else:
        main()
