"""Surface looks of a walk's rendered world (geometry unchanged; only render materials).

- ``as-is``: the IFC's own surface styles, face by face (ifcopenshell's material per triangle);
- ``pale``: low-contrast pastel paint, one of a few close tones per wall, near-white ceilings, pale
  floors, hardly any texture (the hard case for line detection);
- ``textured``: the kind colours with strong procedural texture on walls and floors.
Objects not in the BIM (clutter, people, floor planes, ceilings) keep their kind's material.
"""

from __future__ import annotations

import numpy as np

from .scene import MATERIALS

LOOKS = ("as-is", "pale", "textured")
PASTELS = ((0.86, 0.84, 0.79), (0.84, 0.85, 0.82), (0.87, 0.83, 0.80), (0.83, 0.84, 0.86), (0.85, 0.86, 0.80))
PALE = {
    "ceiling": (0.90, 0.90, 0.88),
    "floor": (0.80, 0.78, 0.74),
    "slab": (0.84, 0.83, 0.80),
    "door": (0.82, 0.80, 0.76),
    "window": (0.78, 0.82, 0.85),
    "column": (0.85, 0.84, 0.81),
    "stair": (0.80, 0.79, 0.76),
}


def restyle(world: list[dict], model, look: str, rng: np.random.Generator) -> tuple[list[dict], dict]:
    """(render meshes, materials {key: spec}) of ``world`` (scene render meshes) in ``look``."""
    mats = {k: dict(v) for k, v in MATERIALS.items()}
    if look == "textured":
        for k, amp in (("wall", 0.45), ("floor", 0.6), ("ceiling", 0.2), ("column", 0.4), ("slab", 0.4)):
            mats[k]["texture"] = amp
        return world, mats
    if look == "pale":
        out = []
        for m in world:
            kind = m["material"]
            if m.get("guid") is None:
                out.append(m)
                continue
            rgb = PASTELS[int(rng.integers(len(PASTELS)))] if kind == "wall" else PALE.get(kind)
            if rgb is None:
                out.append(m)
                continue
            key = f"pale:{kind}:{rgb}"
            mats[key] = {"rgba": (*rgb, 1.0), "texture": 0.03, "roughness": 0.9}
            out.append({**m, "material": key})
        return out, mats
    # as-is: split every BIM mesh by the IFC material of its faces
    by_guid = {}
    for em in model.meshes:
        by_guid.setdefault(em.element.guid, em)
    out = []
    for m in world:
        em = by_guid.get(m.get("guid"))
        if em is None:
            out.append(m)
            continue
        faces = np.asarray(m["faces"])
        mid = _face_materials(em, faces)
        for k in np.unique(mid):
            sel = mid == k
            if k < 0:
                out.append({**m, "faces": faces[sel]})
                continue
            spec = model.materials[k]
            key = f"ifc:{k}"
            if key not in mats:
                rgba = tuple(float(c) for c in spec["rgba"][:3]) + (1.0,)
                mats[key] = {
                    "rgba": rgba,
                    "texture": 0.08,
                    "roughness": 0.8 if spec["rgba"][3] > 0.5 else 0.1,
                }
            out.append({**m, "name": f"{m['name']} {k}", "faces": faces[sel], "material": key})
    return out, mats


def _face_materials(em, faces: np.ndarray) -> np.ndarray:
    """IFC material index of each of ``faces`` (a subset of the element mesh's faces, same vertices)."""
    ef = np.asarray(em.faces, dtype=np.int64)
    n = int(max(ef.max(), faces.max())) + 1
    key_e = (ef[:, 0] * n + ef[:, 1]) * n + ef[:, 2]
    key_f = (faces[:, 0].astype(np.int64) * n + faces[:, 1]) * n + faces[:, 2]
    order = np.argsort(key_e)
    pos = np.clip(np.searchsorted(key_e[order], key_f), 0, len(ef) - 1)
    found = key_e[order][pos] == key_f
    return np.where(found, np.asarray(em.material_ids)[order][pos], -1)
