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

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_path, read_json, write_json
from ..formats.cloud_headers import parse_ply_header
from ..formats.values import number
from .sampling import BimMap

FORMAT = "bimloc-map/1"
_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4", "uint": "<u4",
              "float": "<f4", "double": "<f8", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
              "int32": "<i4", "uint32": "<u4", "float32": "<f4", "float64": "<f8"}
POINT_DTYPE = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
                        ("element", "<i4")])
FACE_DTYPE = np.dtype([("n", "u1"), ("v", "<i4", (3,)), ("element", "<i4")])


def sidecar_paths(map_path) -> tuple[Path, Path, Path]:
    """(MAP.ply, MAP.elements.json, MAP.mesh.ply) for a map path (with or without .ply; any other suffix is
    an error, since the map is always PLY)."""
    p = Path(map_path)
    if p.suffix and p.suffix.lower() != ".ply" and not p.suffix[1:].isdigit():
        raise InputError(f"{p}: a BIMLoc map is a PLY file: name it {p.with_suffix('.ply').name} "
                         "(or give no suffix)")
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
    (read as field ``vertex_indices`` of shape (3,)). The header is checked first (parse_ply_header)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: file does not exist")
    header = parse_ply_header(path)
    if header.format != "binary_little_endian":
        raise InputError(f"{path}: only binary_little_endian PLY is read here, not {header.format}")
    raw = path.read_bytes()
    out, offset = {}, header.body_start
    for el in header.elements:
        fields = [(name, _PLY_TYPES[t]) for name, t in el.properties]
        for name, count_type, item_type in el.lists:
            if _PLY_TYPES[count_type] != "u1":
                raise InputError(f"{path}: element {el.name}: list counts must be uchar, got {count_type}")
            fields += [(f"{name}__n", "u1"), (name, _PLY_TYPES[item_type], (3,))]
        dtype = np.dtype(_ordered(el, fields))
        if offset + dtype.itemsize * el.count > len(raw):
            raise InputError(f"{path}: truncated: element {el.name} needs {dtype.itemsize * el.count} bytes")
        arr = np.frombuffer(raw, dtype=dtype, count=el.count, offset=offset)
        for name, _, _ in el.lists:
            if el.count and not np.all(arr[f"{name}__n"] == 3):
                raise InputError(f"{path}: element {el.name} has non-triangle faces")
        out[el.name] = arr
        offset += dtype.itemsize * el.count
    return out


def _ordered(el, fields):
    """The fields in the header's order (parse_ply_header keeps lists apart from fixed properties)."""
    order = {name: k for k, name in enumerate(el.order)}
    def rank(f):
        return order[f[0].removesuffix("__n")] - (0.5 if f[0].endswith("__n") else 0)

    return sorted(fields, key=rank)


def write_map(map_path, bim_map: BimMap) -> tuple[Path, Path, Path]:
    """Write MAP.ply, MAP.elements.json and MAP.mesh.ply; returns their paths."""
    ply, elements, mesh = sidecar_paths(map_path)
    write_points_ply(ply, bim_map.points, bim_map.normals, bim_map.element)
    write_mesh_ply(mesh, bim_map.mesh_vertices, bim_map.mesh_faces, bim_map.face_element)
    write_json(elements, {"format": FORMAT, "source": bim_map.source, "storey": bim_map.storey,
                          "density_pts_per_m2": bim_map.density_pts_per_m2, "n_points": len(bim_map.points),
                          "info": bim_map.info, "elements": bim_map.elements})
    return ply, elements, mesh


def _fields(path, arrays: dict, element: str, names: tuple[str, ...]) -> np.ndarray:
    arr = arrays.get(element)
    missing = [n for n in names if arr is None or n not in arr.dtype.names]
    if missing:
        raise InputError(f"{path}: not a BIMLoc map file: element {element!r} needs the properties "
                         f"{', '.join(names)} (missing {', '.join(missing)})")
    return arr


def read_map(map_path) -> BimMap:
    """Read the three files written by ``write_map``; every array checked (finite coordinates, element
    indices into MAP.elements.json, face indices into the mesh's vertices)."""
    ply, elements_path, mesh_path = sidecar_paths(map_path)
    pts = _fields(ply, read_ply(ply), "vertex", ("x", "y", "z", "nx", "ny", "nz", "element"))
    mesh = read_ply(mesh_path)
    v = _fields(mesh_path, mesh, "vertex", ("x", "y", "z"))
    f = _fields(mesh_path, mesh, "face", ("vertex_indices", "element"))
    if not elements_path.is_file():
        raise InputError(f"{elements_path}: file does not exist (written beside {ply.name})")
    meta = read_json(elements_path, "map elements file")
    elements = meta.get("elements") if isinstance(meta, dict) else None
    if not isinstance(elements, list) or not all(isinstance(e, dict) for e in elements):
        raise InputError(f"{elements_path}: expected {{\"format\": \"{FORMAT}\", \"elements\": [{{\"index\", "
                         "\"guid\", ...}}, ...]}")
    for k, e in enumerate(elements):
        if e.get("index") != k:
            raise InputError(f"{elements_path}: elements[{k}] has index {e.get('index')!r}, expected {k}")
    points = np.column_stack([pts["x"], pts["y"], pts["z"]]).astype(np.float64)
    normals = np.column_stack([pts["nx"], pts["ny"], pts["nz"]]).astype(np.float64)
    vertices = np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64)
    for path, name, a in ((ply, "point", points), (ply, "normal", normals), (mesh_path, "vertex", vertices)):
        if not np.isfinite(a).all():
            k = int(np.argmin(np.isfinite(a).all(axis=1)))
            raise InputError(f"{path}: {name} {k} is not finite ({a[k].tolist()})")
    for path, name, idx, n in ((ply, "point element", pts["element"], len(elements)),
                               (mesh_path, "face element", f["element"], len(elements)),
                               (mesh_path, "face vertex", f["vertex_indices"], len(vertices))):
        if idx.size and (idx.min() < 0 or idx.max() >= n):
            raise InputError(f"{path}: {name} indices must be in 0..{n - 1}, "
                             f"got {int(idx.min())}..{int(idx.max())}")
    density = number(meta.get("density_pts_per_m2", 0.0), str(elements_path), "density_pts_per_m2")
    info = meta.get("info", {})
    return BimMap(points, normals, pts["element"].astype(np.int32), elements, vertices,
                  f["vertex_indices"].astype(np.int32), f["element"].astype(np.int32), float(density),
                  meta.get("storey"), str(meta.get("source", "")), info if isinstance(info, dict) else {})
