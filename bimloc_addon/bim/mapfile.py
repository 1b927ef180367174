"""Localization map files, side by side (BIM frame, metres):

``MAP.ply`` — binary little-endian PLY, one vertex per sample point::

    element vertex N
    property double x / y / z        position
    property float nx / ny / nz      unit normal pointing out of the element
    property int element             index into MAP.elements.json

``MAP.mesh.ply`` — the sampled storeys' triangles (for raycasting)::

    element vertex V   (property double x / y / z)
    element face F     (property list uchar int vertex_indices; property int element)

``MAP.elements.json`` — ``{"format": "bimloc-map/1", "source", "storey", "density_pts_per_m2", "info",
"elements": [{"index", "guid", "ifc_class", "name", "storey"}, ...]}``; ``elements[i]["index"] == i``.

open3d reads MAP.ply's positions and normals (it ignores ``element``); ``read_map`` reads everything.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_path, write_json
from .sampling import BimMap

FORMAT = "bimloc-map/1"
_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4", "uint": "<u4",
              "float": "<f4", "double": "<f8", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
              "int32": "<i4", "uint32": "<u4", "float32": "<f4", "float64": "<f8"}
POINT_DTYPE = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
                        ("element", "<i4")])
FACE_DTYPE = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("element", "<i4")])


def sidecar_paths(map_path) -> tuple[Path, Path, Path]:
    """(MAP.ply, MAP.elements.json, MAP.mesh.ply) for a map path (with or without .ply)."""
    p = Path(map_path)
    stem = p.with_suffix("") if p.suffix.lower() == ".ply" else p
    return stem.with_suffix(".ply"), Path(f"{stem}.elements.json"), Path(f"{stem}.mesh.ply")


def _header(comment: str, elements: list[tuple[str, int, list[str]]]) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0", f"comment {comment}"]
    for name, count, props in elements:
        lines.append(f"element {name} {count}")
        lines += [f"property {p}" for p in props]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def write_points_ply(path, points, normals, element) -> None:
    data = np.empty(len(points), dtype=POINT_DTYPE)
    for i, a in enumerate("xyz"):
        data[a] = points[:, i]
        data["n" + a] = normals[:, i]
    data["element"] = element
    head = _header("BIMLoc map: BIM frame, metres; element indexes MAP.elements.json",
                   [("vertex", len(data), ["double x", "double y", "double z",
                                           "float nx", "float ny", "float nz", "int element"])])
    with atomic_path(path) as tmp:
        tmp.write_bytes(head + data.tobytes())


def write_mesh_ply(path, vertices, faces, face_element) -> None:
    v = np.ascontiguousarray(vertices, dtype="<f8")
    f = np.empty(len(faces), dtype=FACE_DTYPE)
    f["n"], f["v"], f["element"] = 3, faces, face_element
    head = _header("BIMLoc map mesh: BIM frame, metres; face element indexes MAP.elements.json",
                   [("vertex", len(v), ["double x", "double y", "double z"]),
                    ("face", len(f), ["list uchar int vertex_indices", "int element"])])
    with atomic_path(path) as tmp:
        tmp.write_bytes(head + v.tobytes() + f.tobytes())


def read_ply(path) -> dict[str, np.ndarray]:
    """A binary little-endian PLY as {element name: structured array}; a face list must hold triangles
    (read as field ``vertex_indices`` of shape (3,))."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file does not exist")
    raw = path.read_bytes()
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file (no 'ply' magic or no 'end_header')")
    body_start = raw.index(b"\n", end) + 1
    header = raw[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in [h.strip() for h in header]:
        raise InputError(f"{path}: only binary_little_endian PLY is read here")
    elements: list[tuple[str, int, list]] = []
    for line in header:
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "element":
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property" and elements:
            if tok[1] == "list":
                if _PLY_TYPES.get(tok[2]) != "u1":
                    raise InputError(f"{path}: list counts must be uchar, got {tok[2]}")
                elements[-1][2].extend([(f"{tok[4]}__n", "u1"), (tok[4], _PLY_TYPES[tok[3]], (3,))])
            else:
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
    out, offset = {}, body_start
    for name, count, fields in elements:
        dtype = np.dtype(fields)
        if offset + dtype.itemsize * count > len(raw):
            raise InputError(f"{path}: truncated: element {name} needs {dtype.itemsize * count} bytes")
        arr = np.frombuffer(raw, dtype=dtype, count=count, offset=offset)
        for f in fields:
            if f[0].endswith("__n") and count and not np.all(arr[f[0]] == 3):
                raise InputError(f"{path}: element {name} has non-triangle faces")
        out[name] = arr
        offset += dtype.itemsize * count
    return out


def write_map(map_path, bim_map: BimMap) -> tuple[Path, Path, Path]:
    """Write MAP.ply, MAP.elements.json and MAP.mesh.ply; returns their paths."""
    ply, elements, mesh = sidecar_paths(map_path)
    write_points_ply(ply, bim_map.points, bim_map.normals, bim_map.element)
    write_mesh_ply(mesh, bim_map.mesh_vertices, bim_map.mesh_faces, bim_map.face_element)
    write_json(elements, {"format": FORMAT, "source": bim_map.source, "storey": bim_map.storey,
                          "density_pts_per_m2": bim_map.density_pts_per_m2, "n_points": len(bim_map.points),
                          "info": bim_map.info, "elements": bim_map.elements})
    return ply, elements, mesh


def read_map(map_path) -> BimMap:
    """Read the three files written by ``write_map``."""
    ply, elements_path, mesh_path = sidecar_paths(map_path)
    pts = read_ply(ply).get("vertex")
    if pts is None or "element" not in pts.dtype.names:
        raise InputError(f"{ply}: not a BIMLoc map (no vertex element with an 'element' property)")
    mesh = read_ply(mesh_path)
    try:
        meta = json.loads(elements_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{elements_path}: file does not exist (written beside {ply.name})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{elements_path}:{exc.lineno}: not JSON ({exc.msg})") from None
    v = mesh["vertex"]
    f = mesh["face"]
    return BimMap(np.column_stack([pts["x"], pts["y"], pts["z"]]).astype(np.float64),
                  np.column_stack([pts["nx"], pts["ny"], pts["nz"]]).astype(np.float64),
                  pts["element"].astype(np.int32), meta["elements"],
                  np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64),
                  f["vertex_indices"].astype(np.int32), f["element"].astype(np.int32),
                  float(meta.get("density_pts_per_m2", 0.0)), meta.get("storey"), meta.get("source", ""),
                  meta.get("info", {}))
