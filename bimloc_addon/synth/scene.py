"""Meshes for rendering and raycasting: as-planned (triangulated from the written IFC) and as-built.

A render mesh is a dict ``{"name", "vertices" (N,3 float64, BIM frame, m), "faces" (M,3), "material",
"guid", "ifc_class"}``; ``material`` is a key of ``MATERIALS``. Slabs are split by face orientation into
``floor`` (faces looking up), ``ceiling`` (looking down) and ``slab`` (edges), as finishes differ.
"""

from __future__ import annotations

import numpy as np

from ..bim.model import BimModel
from .ifc_write import KIND_RGB

# Render materials: colour, procedural texture amplitude (relative), roughness (Cycles).
MATERIALS = {k: {"rgba": (*rgb, 1.0), "texture": 0.12, "roughness": 0.85} for k, rgb in KIND_RGB.items()}
MATERIALS["floor"].update(texture=0.3, roughness=0.6)
MATERIALS["ceiling"].update(texture=0.05)
MATERIALS["door"].update(texture=0.2, roughness=0.5)
MATERIALS["window"].update(texture=0.02, roughness=0.1)
MATERIALS["clutter"].update(texture=0.3)
MATERIALS["marker"].update(texture=0.0)


def planned_meshes(model: BimModel, kind_by_guid: dict[str, str]) -> list[dict]:
    """One render mesh per IFC product (slabs: one per finish), in world coordinates, in STEP id order."""
    out = []
    for m in sorted(model.meshes, key=lambda m: m.element.step_id):  # the iterator's order varies
        v = (
            m.vertices
            if np.allclose(m.matrix, np.eye(4))
            else m.vertices @ m.matrix[:3, :3].T + m.matrix[:3, 3]
        )
        kind = kind_by_guid.get(m.element.guid, "wall")
        base = {"guid": m.element.guid, "ifc_class": m.element.ifc_class, "element_name": m.element.name}
        if kind == "slab":
            tri = v[m.faces]
            nz = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            nz = nz[:, 2] / np.maximum(np.linalg.norm(nz, axis=1), 1e-12)
            for finish, sel in (("floor", nz > 0.9), ("ceiling", nz < -0.9), ("slab", np.abs(nz) <= 0.9)):
                if sel.any():
                    out.append(
                        {
                            **base,
                            "name": f"{m.element.name} {finish}",
                            "vertices": v,
                            "faces": m.faces[sel],
                            "material": finish,
                        }
                    )
        else:
            out.append({**base, "name": m.element.name, "vertices": v, "faces": m.faces, "material": kind})
    return out


def moved(meshes: list[dict], guid: str, offset) -> list[dict]:
    """The meshes with every mesh of element ``guid`` translated by ``offset`` (metres)."""
    off = np.asarray(offset, dtype=np.float64)
    return [({**m, "vertices": m["vertices"] + off} if m.get("guid") == guid else m) for m in meshes]


def combined(meshes: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One triangle soup: vertices, faces, mesh index per face (index into ``meshes``)."""
    verts, faces, owner, n = [], [], [], 0
    for i, m in enumerate(meshes):
        verts.append(m["vertices"])
        faces.append(np.asarray(m["faces"]) + n)
        owner.append(np.full(len(m["faces"]), i, dtype=np.int32))
        n += len(m["vertices"])
    return np.vstack(verts), np.vstack(faces).astype(np.int64), np.concatenate(owner)


def clutter_mesh(c: dict) -> dict:
    """Render mesh of a clutter box from its manifest entry (``center_m``, ``size_m``)."""
    from .world import box_mesh

    lo = np.subtract(c["center_m"], np.divide(c["size_m"], 2))
    v, f = box_mesh(lo, lo + np.asarray(c["size_m"], dtype=np.float64))
    return {
        "name": c["name"],
        "vertices": v,
        "faces": f,
        "material": "clutter",
        "guid": None,
        "ifc_class": None,
    }


BOX_KINDS = {"clutter": "clutter", "floor_plane": "floor", "suspended_ceiling": "ceiling"}


def person_mesh_at(d: dict) -> dict:
    """Render mesh of a standing person (tapered body and head) from a ``kind: person`` entry."""
    from .world import cylinder_mesh, merge_meshes

    x, y, z = d["position_m"]
    s = float(d.get("height_m", 1.76)) / 1.76
    body = cylinder_mesh((x, y), z, z + 1.5 * s, 0.17, 0.22, segments=16)
    head = cylinder_mesh((x, y), z + 1.52 * s, z + 1.76 * s, 0.11, 0.09, segments=12)
    v, f = merge_meshes([body, head])
    return {"name": d["name"], "vertices": v, "faces": f, "material": "person", "guid": None,
            "ifc_class": None}


def as_built(planned: list[dict], deviations: list[dict]) -> list[dict]:
    """Apply the manifest's ``deviations``: kind "moved" (guid + offset_m), "removed" (guid: not
    rendered), "clutter" / "floor_plane" / "suspended_ceiling" (a box: center_m, size_m) and "person"
    (position_m on the floor, height_m)."""
    out = list(planned)
    for d in deviations:
        if d["kind"] == "moved":
            out = moved(out, d["guid"], d["offset_m"])
        elif d["kind"] == "removed":
            out = [m for m in out if m.get("guid") != d["guid"]]
        elif d["kind"] in BOX_KINDS:
            out.append({**clutter_mesh(d), "material": BOX_KINDS[d["kind"]]})
        elif d["kind"] == "person":
            out.append(person_mesh_at(d))
    return out


def as_built_from_scene(folder) -> list[dict]:
    """The as-built meshes of a written scene: its model.ifc triangulated, plus its manifest's deviations."""
    import json
    from pathlib import Path

    from ..bim.model import load_model

    folder = Path(folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    kinds = manifest.get("model", {}).get("element_kinds", {})
    return as_built(planned_meshes(load_model(folder / "model.ifc"), kinds), manifest.get("deviations", []))
