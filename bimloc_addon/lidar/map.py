"""The BIM map that scans are tracked in: points with outward normals and the element each came from.

Read from ``MAP.ply`` (x, y, z, nx, ny, nz, element) with ``MAP.elements.json`` (element index ->
GlobalId, IFC class, storey) and ``MAP.mesh.ply`` (triangles with an element per face, for exact
distances and snapshots) beside it, as ``bim.mapfile`` writes them. Points are float64 in the BIM
frame (metres, Z up); normals point out of the element (towards where a sensor can see the face from).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputError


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
    storey_elevations: dict = field(default_factory=dict)  # storey name -> elevation m (IFC), when known
    cache: dict | None = None  # {'path', 'hit'} when read from or written to the model's map cache
    _trees: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        if len(self.points) < 10:
            raise GeometryError(f"{self.source or 'map'}: only {len(self.points)} map points")

    def storey_of_point(self) -> np.ndarray:
        """Storey name per map point (None where the element has no storey)."""
        if not len(self.element):
            return np.zeros(0, dtype=object)
        lut = np.full(int(self.element.max()) + 2, None, dtype=object)  # last slot: element -1
        for i, e in self.elements.items():
            if 0 <= i < len(lut) - 1:
                lut[i] = e.storey
        return lut[self.element]

    def storey_bands(self) -> list[tuple[str, float, float]]:
        """(storey, z_low, z_high) height bands, sorted: a storey's band runs from the lowest point of its
        elements to the next storey's lowest point (a sensor between them is on this storey). Cached."""
        if "bands" not in self._trees:
            self._trees["bands"] = self._storey_bands()
        return self._trees["bands"]

    def _storey_bands(self) -> list[tuple[str, float, float]]:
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


def map_from_mesh(vertices, faces, face_element, elements: dict[int, ElementInfo] | None = None,
                  density_pts_m2: float = 100.0, seed: int = 0, source: str = "mesh",
                  storey_elevations: dict | None = None) -> BimMap:
    """A map sampled from triangles wound outwards (``bim.sampling``'s systematic area-weighted samples;
    no hidden-face removal: for a model use ``map_from_model``)."""
    from ..bim.sampling import sample_triangles, triangle_normals_areas

    normals, _ = triangle_normals_areas(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    pts, tri = sample_triangles(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), density_pts_m2,
                                np.random.default_rng(seed))
    nrm, el = normals[tri], np.asarray(face_element, dtype=np.int32)[tri]
    mesh = (np.asarray(vertices, np.float64), np.asarray(faces, np.int64), np.asarray(face_element, np.int32))
    return BimMap(pts, nrm, el, elements or {}, mesh, source, dict(storey_elevations or {}))


def from_map_file(bm, source: str = "") -> BimMap:
    """The tracker's view of a ``bim.sampling.BimMap`` (as ``bim.mapfile.read_map`` returns it)."""
    elements = {int(e["index"]): ElementInfo(int(e["index"]), str(e.get("guid") or ""),
                                             str(e.get("ifc_class") or ""), e.get("storey"),
                                             str(e.get("name") or "")) for e in bm.elements}
    normals = np.asarray(bm.normals, dtype=np.float64)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    mesh = (np.asarray(bm.mesh_vertices, np.float64), np.asarray(bm.mesh_faces, np.int64),
            np.asarray(bm.face_element, np.int32))
    elevations = {str(k): float(v) for k, v in (bm.info or {}).get("storey_elevations", {}).items()}
    return BimMap(np.asarray(bm.points, np.float64), normals, np.asarray(bm.element, np.int32), elements,
                  mesh, source or bm.source, elevations)


def read_map(path) -> BimMap:
    """MAP.ply with MAP.elements.json and MAP.mesh.ply beside it (``bim.mapfile`` format)."""
    from ..bim.mapfile import read_map as read_map_files

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: map file does not exist")
    return from_map_file(read_map_files(path), str(path))


def write_map(path, bim_map: BimMap) -> None:
    """Write a map in the ``bim.mapfile`` format (it needs the mesh)."""
    from ..bim.mapfile import write_map as write_map_files
    from ..bim.sampling import BimMap as MapFile

    if bim_map.mesh is None:
        raise InputError(f"{path}: a map file needs the BIM triangles (MAP.mesh.ply)")
    v, f, fe = bim_map.mesh
    elements = [{"index": e.index, "guid": e.guid, "ifc_class": e.ifc_class, "name": e.name,
                 "storey": e.storey} for e in sorted(bim_map.elements.values(), key=lambda e: e.index)]
    write_map_files(path, MapFile(bim_map.points, bim_map.normals, bim_map.element, elements, v,
                                  np.asarray(f, np.int32), fe, source=bim_map.source))


MAP_CACHE_VERSION = 1  # bump when sampling changes what a cached map holds


def map_cache_path(path, density_pts_m2: float, storey: str | None = None, cache_dir=None) -> Path:
    """Where the map of model ``path`` is cached: ``MODEL.ifc.bimloc-cache/map-<key>.ply`` beside the
    model (``cache_dir`` instead when given, or when the model's folder is not writable: then
    ``$BIMLOC_CACHE`` or ``~/.cache/bimloc``). The key is the IFC file's SHA-256 and the sampling options."""
    import hashlib
    import os

    path = Path(path)
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    storey_key = hashlib.sha256(str(storey).encode()).hexdigest()[:8]
    opts = f"d{density_pts_m2:g}-s{storey_key}-seed0-v{MAP_CACHE_VERSION}"
    name = f"map-{h.hexdigest()[:20]}-{opts}.ply"
    if cache_dir is None:
        beside = path.parent / f"{path.name}.bimloc-cache"
        if os.access(beside if beside.is_dir() else path.parent, os.W_OK):
            return beside / name
        cache_dir = os.environ.get("BIMLOC_CACHE") or Path.home() / ".cache" / "bimloc"
    return Path(cache_dir) / name


def map_from_model(path, density_pts_m2: float = 50.0, storey: str | None = None, cache: bool = True,
                   cache_dir=None) -> BimMap:
    """Triangulate an IFC model and sample it into a map (``bim.sampling.build_map``). With ``cache``
    the map is built once per model and options and read back on later calls (``map_cache_path``);
    ``BimMap.cache`` says which file and whether it was read."""
    from ..bim.mapfile import read_map as read_map_files
    from ..bim.mapfile import write_map as write_map_files
    from ..bim.model import load_model
    from ..bim.sampling import build_map

    if not Path(path).is_file():
        raise InputError(f"{path}: model file does not exist")
    cached = map_cache_path(path, density_pts_m2, storey, cache_dir) if cache else None
    if cached is not None and cached.is_file():
        try:
            m = from_map_file(read_map_files(cached), str(path))
            m.cache = {"path": str(cached), "hit": True}
            return m
        except (InputError, OSError, ValueError, KeyError):
            pass  # a damaged cache entry is rebuilt
    bm = build_map(load_model(path), storey, density_pts_m2)
    m = from_map_file(bm, str(path))
    if cached is not None:
        try:
            cached.parent.mkdir(parents=True, exist_ok=True)
            write_map_files(cached, bm)
            m.cache = {"path": str(cached), "hit": False}
        except OSError:
            pass  # a read-only place: run without the cache
    return m
