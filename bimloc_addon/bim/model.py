"""IFC models triangulated with ifcopenshell.geom, per product, with element identity and storey.

Coordinates are metres (ifcopenshell converts the file's units) in the IFC world frame, float64.
"""

from __future__ import annotations

import multiprocessing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputError
from ..progress import CancelFn, ProgressFn, check_cancel, no_progress

DEFAULT_EXCLUDE = ("IfcSpace", "IfcOpeningElement")


@dataclass
class Element:
    """One IFC product with geometry."""

    index: int
    guid: str
    ifc_class: str
    name: str
    storey: str | None
    step_id: int


@dataclass
class ElementMesh:
    element: Element
    vertices: np.ndarray  # (N, 3) float64, metres; world frame unless loaded with world_coords=False
    faces: np.ndarray  # (M, 3) int32
    matrix: np.ndarray  # (4, 4) placement, identity for world coordinates
    representation_id: int  # shared by products that share a representation
    material_ids: np.ndarray  # (M,) index into BimModel.materials, -1 none


@dataclass
class BimModel:
    path: Path
    schema: str
    meshes: list[ElementMesh]
    storeys: list[tuple[str, float]]  # (name, elevation m), sorted by elevation
    failures: list[dict] = field(default_factory=list)  # {"guid", "ifc_class", "reason"}
    materials: list[dict] = field(default_factory=list)  # {"name", "rgba"}
    n_with_representation: int = 0

    @property
    def elements(self) -> list[Element]:
        return [m.element for m in self.meshes]

    def combined(self, storey: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All triangles in one mesh: vertices (N,3), faces (M,3), element index per face (M,)."""
        verts, faces, owner, n = [], [], [], 0
        for m in self.meshes:
            if storey is not None and m.element.storey != storey:
                continue
            v = m.vertices if np.allclose(m.matrix, np.eye(4)) else m.vertices @ m.matrix[:3, :3].T + m.matrix[:3, 3]
            verts.append(v)
            faces.append(m.faces + n)
            owner.append(np.full(len(m.faces), m.element.index, dtype=np.int32))
            n += len(v)
        if not verts:
            raise GeometryError(f"{self.path}: no triangles" + (f" on storey {storey!r}" if storey else ""))
        return np.vstack(verts), np.vstack(faces).astype(np.int32), np.concatenate(owner)


def open_ifc(path):
    """Open an IFC file with a clear error naming the file and the cause."""
    import ifcopenshell

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: file does not exist")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    with path.open("rb") as fh:
        head = fh.read(64)
    if not head.lstrip().startswith(b"ISO-10303-21"):
        raise InputError(f"{path}: not an IFC (STEP) file: it does not start with 'ISO-10303-21'")
    try:
        f = ifcopenshell.open(str(path))
    except Exception as exc:  # ifcopenshell raises plain Exceptions for parse errors
        raise InputError(f"{path}: cannot be read as IFC ({type(exc).__name__}: {exc})") from None
    if f.schema not in ("IFC2X3", "IFC4", "IFC4X3", "IFC4X3_ADD2"):
        raise InputError(f"{path}: unsupported IFC schema {f.schema!r} (expected IFC2X3, IFC4 or IFC4X3)")
    if not f.by_type("IfcProject"):
        raise InputError(f"{path}: no IfcProject: the file is truncated or not a complete IFC model")
    return f


def storey_of(product) -> str | None:
    """Name of the IfcBuildingStorey that contains the product (through its spatial containers)."""
    import ifcopenshell.util.element as ue

    c = ue.get_container(product)
    while c is not None and not c.is_a("IfcBuildingStorey"):
        c = ue.get_aggregate(c) or ue.get_container(c)
    return (c.Name or f"#{c.id()}") if c is not None else None


def list_storeys(f) -> list[tuple[str, float]]:
    import ifcopenshell.util.unit as uu

    scale = uu.calculate_unit_scale(f)
    out = [(s.Name or f"#{s.id()}", float(s.Elevation or 0.0) * scale) for s in f.by_type("IfcBuildingStorey")]
    return sorted(out, key=lambda s: s[1])


def load_model(path, exclude_classes=DEFAULT_EXCLUDE, storeys=None, world_coords: bool = True,
               threads: int | None = None, progress: ProgressFn = no_progress,
               cancelled: CancelFn | None = None, ifc_file=None) -> BimModel:
    """Triangulate every product with a body representation.

    ``world_coords=False`` keeps vertices in the representation's frame and puts the placement in
    ``matrix`` (products sharing a representation then share ``representation_id``). Products that fail
    to triangulate are listed in ``failures`` with the reason; none is dropped silently.
    """
    import ifcopenshell.geom

    path = Path(path)
    f = ifc_file if ifc_file is not None else open_ifc(path)
    exclude = set(exclude_classes or ())
    products = [p for p in f.by_type("IfcProduct")
                if getattr(p, "Representation", None) is not None and not any(p.is_a(c) for c in exclude)]
    storey_by_id = {p.id(): storey_of(p) for p in products}
    if storeys:
        wanted = set(storeys)
        products = [p for p in products if storey_by_id[p.id()] in wanted]
    n_total = len(products)
    model = BimModel(path, f.schema, [], list_storeys(f), n_with_representation=n_total)
    if not products:
        raise GeometryError(f"{path}: no products with geometry" + (f" on storeys {storeys}" if storeys else ""))
    settings = ifcopenshell.geom.settings()
    settings.set("use-world-coords", world_coords)
    settings.set("weld-vertices", True)
    it = ifcopenshell.geom.iterator(settings, f, threads or multiprocessing.cpu_count(), include=products)
    materials: dict[str, int] = {}
    done_ids = set()
    if it.initialize():
        while True:
            check_cancel(cancelled)
            shape = it.get()
            product = f.by_id(shape.id)
            g = shape.geometry
            verts = np.asarray(g.verts, dtype=np.float64).reshape(-1, 3)
            faces = np.asarray(g.faces, dtype=np.int32).reshape(-1, 3)
            mat_map = []
            for m in g.materials:
                key = m.name
                if key not in materials:
                    materials[key] = len(model.materials)
                    rgb = list(m.diffuse.components) if hasattr(m.diffuse, "components") else [0.8, 0.8, 0.8]
                    alpha = 1.0 - (m.transparency if m.transparency == m.transparency else 0.0)
                    model.materials.append({"name": key, "rgba": [*rgb[:3], alpha]})
                mat_map.append(materials[key])
            mids = np.asarray(g.material_ids, dtype=np.int64)
            mat_ids = np.where(mids >= 0, np.asarray(mat_map + [-1])[np.clip(mids, 0, None)], -1) if len(mat_map) else \
                np.full(len(faces), -1)
            M = np.asarray(shape.transformation.matrix, dtype=np.float64).reshape(4, 4).T
            if len(faces):
                el = Element(len(model.meshes), shape.guid, product.is_a(), product.Name or "",
                             storey_by_id.get(shape.id), shape.id)
                model.meshes.append(ElementMesh(el, verts, faces, M, _representation_key(g.id), mat_ids))
                done_ids.add(shape.id)
            progress(len(done_ids), n_total, f"triangulating {product.is_a()}")
            if not it.next():
                break
    for p in products:
        if p.id() not in done_ids:
            model.failures.append({"guid": p.GlobalId, "ifc_class": p.is_a(), "name": p.Name or "",
                                   "reason": _failure_reason(settings, p)})
    if not model.meshes:
        raise GeometryError(f"{path}: none of the {n_total} products with a representation could be triangulated")
    return model


def _representation_key(geometry_id: str) -> int:
    """ifcopenshell geometry ids look like '355-world-coords' or '355'; the leading number is the
    representation's STEP id, shared between products that map the same representation."""
    head = str(geometry_id).split("-", 1)[0]
    return int(head) if head.isdigit() else hash(geometry_id)


def _failure_reason(settings, product) -> str:
    import ifcopenshell.geom

    try:
        shape = ifcopenshell.geom.create_shape(settings, product)
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}".strip()
    if shape is None or not len(shape.geometry.faces):
        return "representation produced no triangles"
    return "skipped by the geometry iterator"
