"""The BIM map that scans are tracked in: points with outward normals and the element each came from.

Read from ``MAP.ply`` (x, y, z, nx, ny, nz, element) with ``MAP.elements.json`` beside it (element
index -> GlobalId, IFC class, storey) and, when present, ``MAP.mesh.ply`` (triangles with an element
per face) for exact distances and snapshots. Points are float64 in the BIM frame (metres, Z up); normals
point out of the element (towards where a sensor can see the face from).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputError
from ..fileio import atomic_path


@dataclass
class ElementInfo:
    index: int
    guid: str
    ifc_class: str = ""
    storey: str | None = None
    name: str = ""


@dataclass
class BimMap:
    points: np.ndarray  # (N, 3) float64, m
    normals: np.ndarray  # (N, 3) float64 unit, outward
    element: np.ndarray  # (N,) int32 element index, -1 unknown
    elements: dict[int, ElementInfo] = field(default_factory=dict)
    mesh: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # vertices, faces, element per face
    source: str = ""
    _trees: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        if len(self.points) < 10:
            raise GeometryError(f"{self.source or 'map'}: only {len(self.points)} map points")

    def storey_of_point(self) -> np.ndarray:
        """Storey name per map point (None where the element has no storey)."""
        names = {i: e.storey for i, e in self.elements.items()}
        return np.array([names.get(int(e)) for e in self.element], dtype=object)

    def storey_bands(self) -> list[tuple[str, float, float]]:
        """(storey, z_low, z_high) height bands, sorted: a storey's band runs from the lowest point of its
        elements to the next storey's lowest point (a sensor between them is on this storey)."""
        per_point = self.storey_of_point()
        lows = []
        for name in sorted({s for s in per_point if s is not None}):
            z = self.points[per_point == name, 2]
            lows.append((float(np.percentile(z, 1.0)), name))
        lows.sort()
        if len(lows) < 2:
            return []
        bands = []
        for k, (z0, name) in enumerate(lows):
            z1 = lows[k + 1][0] if k + 1 < len(lows) else np.inf
            bands.append((name, -np.inf if k == 0 else z0, z1))
        return bands

    def storey_at(self, z: float) -> str | None:
        """The storey whose height band holds a sensor at height ``z`` (None for one-storey maps)."""
        for name, z0, z1 in self.storey_bands():
            if z0 <= z < z1:
                return name
        return None

    def submap(self, storey: str | None, margin_m: float = 0.6):
        """(points, normals, element, kd-tree) for a storey's band widened by ``margin_m`` (slabs modelled
        on either storey are kept), or for the whole map when ``storey`` is None. Cached."""
        if storey in self._trees:
            return self._trees[storey]
        from scipy.spatial import cKDTree

        if storey is None:
            keep = np.ones(len(self.points), dtype=bool)
        else:
            band = next(b for b in self.storey_bands() if b[0] == storey)
            z = self.points[:, 2]
            keep = (z >= band[1] - margin_m) & (z < band[2] + margin_m)
        sub = (self.points[keep], self.normals[keep], self.element[keep])
        self._trees[storey] = (*sub, cKDTree(sub[0]))
        return self._trees[storey]

    def element_label(self, index: int) -> dict:
        e = self.elements.get(int(index))
        if e is None:
            return {"element": int(index), "guid": None, "ifc_class": None, "storey": None, "name": None}
        return {"element": e.index, "guid": e.guid, "ifc_class": e.ifc_class, "storey": e.storey,
                "name": e.name}


def sample_mesh(vertices, faces, face_element, density_pts_m2: float = 100.0, seed: int = 0):
    """Area-uniform random samples of triangles: (points, outward face normals, element) arrays."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    ok = area > 1e-12
    rng = np.random.default_rng(seed)
    counts = rng.poisson(area * density_pts_m2)
    counts[~ok] = 0
    idx = np.repeat(np.arange(len(f)), counts)
    r1, r2 = rng.random(len(idx)), rng.random(len(idx))
    s = np.sqrt(r1)
    pts = (1 - s)[:, None] * a[idx] + (s * (1 - r2))[:, None] * b[idx] + (s * r2)[:, None] * c[idx]
    nrm = cross[idx] / np.maximum(2 * area[idx], 1e-30)[:, None]
    return pts, nrm, np.asarray(face_element, dtype=np.int32)[idx]


def map_from_mesh(vertices, faces, face_element, elements: dict[int, ElementInfo] | None = None,
                  density_pts_m2: float = 100.0, seed: int = 0, source: str = "mesh") -> BimMap:
    pts, nrm, el = sample_mesh(vertices, faces, face_element, density_pts_m2, seed)
    mesh = (np.asarray(vertices, np.float64), np.asarray(faces, np.int64), np.asarray(face_element, np.int32))
    return BimMap(pts, nrm, el, elements or {}, mesh, source)


def _read_elements(path: Path) -> dict[int, ElementInfo]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}:{exc.lineno}: not valid JSON ({exc.msg})") from None
    if isinstance(data, dict) and "elements" in data:
        data = data["elements"]
    rows = data.items() if isinstance(data, dict) else enumerate(data)
    out = {}
    for key, row in rows:
        if not isinstance(row, dict):
            continue
        index = int(row.get("index", key))
        guid = row.get("guid") or row.get("GlobalId") or row.get("global_id") or ""
        out[index] = ElementInfo(index, str(guid),
                                 str(row.get("ifc_class") or row.get("class") or ""), row.get("storey"),
                                 str(row.get("name") or ""))
    return out


def read_mesh_ply(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A triangle PLY with an integer ``element`` per face (as MAP.mesh.ply is written) via plyfile-free
    parsing of the header and numpy; ASCII and binary little-endian."""
    path = Path(path)
    raw = path.read_bytes()
    end = raw.find(b"end_header")
    if not raw.startswith(b"ply") or end < 0:
        raise InputError(f"{path}: not a PLY file")
    header = raw[:end].decode("latin-1").splitlines()
    body = raw[raw.index(b"\n", end) + 1:]
    fmt = next(h.split()[1] for h in header if h.startswith("format"))
    elements, cur = [], None
    for h in header:
        p = h.split()
        if p and p[0] == "element":
            cur = [p[1], int(p[2]), []]
            elements.append(cur)
        elif p and p[0] == "property" and cur is not None:
            cur[2].append(p[1:])
    types = {"float": "f4", "float32": "f4", "double": "f8", "float64": "f8", "int": "i4", "int32": "i4",
             "uint": "u4", "uint32": "u4", "uchar": "u1", "uint8": "u1", "char": "i1", "int8": "i1",
             "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2"}
    if fmt == "ascii":
        tokens = body.split()
        pos = 0
        verts = faces = face_el = None
        for name, n, props in elements:
            if name == "vertex":
                k = len(props)
                arr = np.array(tokens[pos:pos + n * k], dtype=np.float64).reshape(n, k)
                pos += n * k
                verts = arr[:, :3]
            elif name == "face":
                rows = []
                for _ in range(n):
                    cnt = int(tokens[pos])
                    vals = [float(t) for t in tokens[pos + 1:pos + 1 + cnt + len(props) - 1]]
                    pos += 1 + cnt + len(props) - 1
                    rows.append(vals)
                arr = np.array(rows)
                faces = arr[:, :3].astype(np.int64)
                face_el = arr[:, 3].astype(np.int32) if arr.shape[1] > 3 else None
        return verts, faces, face_el
    if fmt != "binary_little_endian":
        raise InputError(f"{path}: PLY format {fmt!r} not supported (ascii or binary_little_endian)")
    pos = 0
    verts = faces = face_el = None
    for name, n, props in elements:
        if name == "vertex" or all(p[0] != "list" for p in props):
            dt = np.dtype([(p[1], "<" + types[p[0]]) for p in props])
            arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
            pos += n * dt.itemsize
            if name == "vertex":
                verts = np.stack([arr["x"], arr["y"], arr["z"]], axis=1).astype(np.float64)
        elif name == "face":
            lst = next(p for p in props if p[0] == "list")
            others = [p for p in props if p[0] != "list"]
            if lst is not props[0]:
                raise InputError(f"{path}: face list must be the first face property")
            dt = np.dtype([("n", "<" + types[lst[1]]), ("v", "<" + types[lst[2]], (3,))]
                          + [(p[1], "<" + types[p[0]]) for p in others])
            arr = np.frombuffer(body, dtype=dt, count=n, offset=pos)
            if n and np.any(arr["n"] != 3):
                raise InputError(f"{path}: only triangle faces are supported")
            pos += n * dt.itemsize
            faces = arr["v"].astype(np.int64)
            if others:
                face_el = arr[others[0][1]].astype(np.int32)
    if verts is None or faces is None:
        raise InputError(f"{path}: a PLY with vertex and face elements expected")
    return verts, faces, face_el


def read_map(path) -> BimMap:
    """MAP.ply (+ MAP.elements.json, MAP.mesh.ply when beside it)."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: map file does not exist")
    with path.open("rb") as fh:
        if not fh.read(3) == b"ply":
            raise InputError(f"{path}: not a PLY map (it does not start with 'ply')")
    cloud = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in cloud.point or len(cloud.point.positions) == 0:
        raise InputError(f"{path}: the map has no points")
    if "normals" not in cloud.point:
        raise InputError(f"{path}: the map has no normals (nx, ny, nz expected per point)")
    pts = cloud.point.positions.numpy().astype(np.float64)
    nrm = cloud.point.normals.numpy().astype(np.float64)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    el = (cloud.point["element"].numpy().reshape(-1).astype(np.int32) if "element" in cloud.point
          else np.full(len(pts), -1, dtype=np.int32))
    stem = path.with_suffix("")
    elements_path = stem.with_name(stem.name + ".elements.json")
    elements = _read_elements(elements_path) if elements_path.is_file() else {}
    mesh_path = stem.with_name(stem.name + ".mesh.ply")
    mesh = None
    if mesh_path.is_file():
        v, f, fe = read_mesh_ply(mesh_path)
        mesh = (v, f, fe if fe is not None else np.full(len(f), -1, dtype=np.int32))
    return BimMap(pts, nrm, el, elements, mesh, str(path))


def map_from_model(path, density_pts_m2: float = 100.0, storey: str | None = None) -> BimMap:
    """Triangulate an IFC model (bim.model) and sample it into a map, with its element table."""
    from ..bim.model import load_model

    model = load_model(path)
    v, f, fe = model.combined(storey)
    elements = {e.index: ElementInfo(e.index, e.guid, e.ifc_class, e.storey, e.name) for e in model.elements}
    return map_from_mesh(v, f, fe, elements, density_pts_m2, source=str(path))


def write_map(path, bim_map: BimMap) -> None:
    """MAP.ply (x y z nx ny nz element), MAP.elements.json and, with a mesh, MAP.mesh.ply (binary)."""
    from ..fileio import write_json

    path = Path(path)
    n = len(bim_map.points)
    rec = np.zeros(n, dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("nx", "<f4"), ("ny", "<f4"),
                             ("nz", "<f4"), ("element", "<i4")])
    for k, name in enumerate(("x", "y", "z")):
        rec[name] = bim_map.points[:, k]
        rec["n" + name] = bim_map.normals[:, k]
    rec["element"] = bim_map.element
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"element vertex {n}\nproperty double x\nproperty double y\nproperty double z\n"
              "property float nx\nproperty float ny\nproperty float nz\nproperty int element\nend_header\n")
    with atomic_path(path, suffix=".ply") as tmp:
        tmp.write_bytes(header.encode("ascii") + rec.tobytes())
    stem = path.with_suffix("")
    write_json(stem.with_name(stem.name + ".elements.json"),
               {str(i): {"guid": e.guid, "ifc_class": e.ifc_class, "storey": e.storey, "name": e.name}
                for i, e in bim_map.elements.items()})
    if bim_map.mesh is not None:
        v, f, fe = bim_map.mesh
        vrec = np.asarray(v, dtype="<f8")
        frec = np.zeros(len(f), dtype=[("n", "u1"), ("v", "<i4", (3,)), ("element", "<i4")])
        frec["n"], frec["v"], frec["element"] = 3, f, fe
        header = ("ply\nformat binary_little_endian 1.0\n"
                  f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
                  f"element face {len(f)}\nproperty list uchar int vertex_indices\nproperty int element\n"
                  "end_header\n")
        with atomic_path(stem.with_name(stem.name + ".mesh.ply"), suffix=".ply") as tmp:
            tmp.write_bytes(header.encode("ascii") + vrec.tobytes() + frec.tobytes())
