"""IFC models triangulated with ifcopenshell.geom, per product, with element identity and storey.

Coordinates are metres (ifcopenshell converts the file's units), float64. The iterator always runs in
each representation's own frame: ``ElementMesh.vertices`` are local and ``ElementMesh.matrix`` places
them in the IFC world frame, so products that map one representation share one vertex array (and one
``geometry_id``). ``world_vertices()`` / ``BimModel.combined()`` give world coordinates.

Which products count: those with a shape representation in a 'Model' context whose identifier is
'Body' (or 'Facetation', or none). Products with a representation but no body (annotations, 2D plans)
are listed in ``BimModel.without_body``; body products that fail to triangulate in ``failures`` with
the reason. Nothing is dropped silently.
"""

from __future__ import annotations

import math
import multiprocessing
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import GeometryError, InputError
from ..progress import CancelFn, ProgressFn, check_cancel, no_progress

DEFAULT_EXCLUDE = ("IfcSpace", "IfcOpeningElement")
SUPPORTED_SCHEMAS = ("IFC2X3", "IFC4", "IFC4X1", "IFC4X2", "IFC4X3", "IFC4X3_ADD1", "IFC4X3_ADD2")
BODY_IDENTIFIERS = ("Body", "Facetation", "Body-Fallback", None)
DERIVED_MISMATCH = "does not match actual type <derived>"
# Spatial elements that become collections; products in an IfcSpace go to the space's storey.
COLLECTION_CLASSES = ("IfcProject", "IfcSite", "IfcBuilding", "IfcBuildingStorey", "IfcFacility",
                      "IfcFacilityPart")


@dataclass
class SpatialNode:
    """A spatial structure element (project, site, building, storey, ...)."""

    guid: str
    ifc_class: str
    name: str
    parent: str | None  # GlobalId of the parent node, None for the project
    elevation: float | None = None  # storeys: metres


@dataclass
class Element:
    """One IFC product with geometry."""

    index: int
    guid: str
    ifc_class: str
    name: str
    storey: str | None
    step_id: int
    container: str | None = None  # GlobalId of the nearest collection-level SpatialNode


@dataclass
class ElementMesh:
    element: Element
    vertices: np.ndarray  # (N, 3) float64, metres, in the representation's frame (see matrix)
    faces: np.ndarray  # (M, 3) int32
    matrix: np.ndarray  # (4, 4) float64 placement: world = matrix @ local
    representation_id: int  # STEP id of the representation; shared by products that map it
    material_ids: np.ndarray  # (M,) index into BimModel.materials, -1 none
    geometry_id: str = ""  # ifcopenshell's geometry id: equal ids mean identical vertices/faces/styles

    def world_vertices(self) -> np.ndarray:
        return self.vertices @ self.matrix[:3, :3].T + self.matrix[:3, 3]


@dataclass
class BimModel:
    path: Path
    schema: str
    meshes: list[ElementMesh]
    storeys: list[tuple[str, float]]  # (name, elevation m), sorted by elevation
    failures: list[dict] = field(default_factory=list)  # {"guid", "ifc_class", "name", "reason"}
    materials: list[dict] = field(default_factory=list)  # {"name", "rgba", "style_id"}
    n_with_representation: int = 0  # products with a body representation (after class/storey filters)
    without_body: list[dict] = field(default_factory=list)  # {"guid", "ifc_class", "name", "representations"}
    spatial: dict[str, SpatialNode] = field(default_factory=dict)  # GlobalId -> node
    georef: dict = field(default_factory=dict)  # see georeference()
    repaired_attributes: dict = field(default_factory=dict)  # IFC class -> '*' placeholders unset in memory
    timings_s: dict = field(default_factory=dict)  # stage -> seconds
    placements: np.ndarray | None = field(default=None, repr=False)  # as loaded (ModelLoader): (N, 4, 4),
    # the meshes' matrices are views of it, in order; once meshes are edited, matrices() is the truth

    @property
    def elements(self) -> list[Element]:
        return [m.element for m in self.meshes]

    def combined(self, storey: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All triangles in world coordinates: vertices (N,3), faces (M,3), element index per face (M,)."""
        verts, faces, owner, n = [], [], [], 0
        for m in self.meshes:
            if storey is not None and m.element.storey != storey:
                continue
            verts.append(m.world_vertices())
            faces.append(m.faces + n)
            owner.append(np.full(len(m.faces), m.element.index, dtype=np.int32))
            n += len(m.vertices)
        if not verts:
            raise GeometryError(f"{self.path}: no triangles" + (f" on storey {storey!r}" if storey else ""))
        return np.vstack(verts), np.vstack(faces).astype(np.int32), np.concatenate(owner)

    def world_bounds(self, matrices: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) corners of all triangles in world coordinates, metres (each geometry's local box
        corners placed by every matrix that uses it). ``matrices``: ``self.matrices()`` if known."""
        if not self.meshes:
            return np.zeros(3), np.zeros(3)
        first, which = geometry_index(self.meshes)
        lo = np.stack([self.meshes[i].vertices.min(0) for i in first])[which]
        hi = np.stack([self.meshes[i].vertices.max(0) for i in first])[which]
        M = self.matrices() if matrices is None else matrices
        R = M[:, :3, :3]
        # the world box of a placed box (centre c, half size h): R c + t -+ |R| h, as of its 8 corners
        centre = np.einsum("nij,nj->ni", R, (lo + hi) / 2.0) + M[:, :3, 3]
        half = np.einsum("nij,nj->ni", np.abs(R), (hi - lo) / 2.0)
        return (centre - half).min(0), (centre + half).max(0)

    def matrices(self) -> np.ndarray:
        """(N, 4, 4) placements of ``meshes`` (world = matrix @ local)."""
        return np.stack([m.matrix for m in self.meshes]) if self.meshes else np.zeros((0, 4, 4))


def geometry_index(meshes: list[ElementMesh]) -> tuple[list[int], np.ndarray]:
    """(index of the first mesh of each distinct ``geometry_id``, (N,) index into that list per mesh)."""
    first: dict[str, int] = {}
    which = np.fromiter((first.setdefault(m.geometry_id, len(first)) for m in meshes), dtype=np.int64,
                        count=len(meshes))
    return np.unique(which, return_index=True)[1].tolist(), which


MIN_IFCOPENSHELL = (0, 8)


def require_ifcopenshell():
    """The ifcopenshell this process has loaded (Bonsai's own, if Bonsai loaded it first), checked to be
    recent enough for the geometry iterator used here; InputError with what to do otherwise."""
    try:
        import ifcopenshell
        import ifcopenshell.geom
    except ImportError as exc:
        raise InputError(f"ifcopenshell is not installed in this Python ({exc}); install the BIMLoc "
                         "requirements or enable Bonsai") from None
    version = getattr(ifcopenshell, "version", "0")
    numbers = tuple(int(x) for x in re.findall(r"\d+", version)[:2])
    if numbers < MIN_IFCOPENSHELL or not hasattr(ifcopenshell.geom, "iterator"):
        where = Path(getattr(ifcopenshell, "__file__", "?")).parent
        raise InputError(f"ifcopenshell {version} (loaded from {where}, perhaps by Bonsai) is older than "
                         f"{'.'.join(map(str, MIN_IFCOPENSHELL))}, which BIMLoc needs: update Bonsai or "
                         "start Blender without it")
    return ifcopenshell


def open_ifc(path):
    """Open an IFC file with a clear error naming the file and the cause."""
    ifcopenshell = require_ifcopenshell()

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: file does not exist")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    with path.open("rb") as fh:
        head = fh.read(64)
        fh.seek(max(0, path.stat().st_size - 256))
        tail = fh.read()
    if not head.lstrip().startswith(b"ISO-10303-21"):
        raise InputError(f"{path}: not an IFC (STEP) file: it does not start with 'ISO-10303-21'")
    if b"END-ISO-10303-21" not in tail:
        raise InputError(f"{path}: truncated: it does not end with 'END-ISO-10303-21;' as STEP files do")
    try:
        f = ifcopenshell.open(str(path))
    except Exception as exc:  # ifcopenshell raises plain Exceptions for parse errors
        what = "unknown IFC schema" if "schema" in str(exc).lower() else "cannot be read as IFC"
        raise InputError(f"{path}: {what} ({type(exc).__name__}: {exc})") from None
    if f.schema_identifier.upper() not in SUPPORTED_SCHEMAS and f.schema not in SUPPORTED_SCHEMAS:
        raise InputError(f"{path}: unsupported IFC schema {f.schema_identifier!r} "
                         "(expected IFC2X3, IFC4 or IFC4X3)")
    if not f.by_type("IfcProject"):
        raise InputError(f"{path}: no IfcProject: the file is truncated or not a complete IFC model")
    _check_length_unit(path, f)
    return f


def _check_length_unit(path, f) -> None:
    """The project's length unit must convert to metres (an unknown unit name is an error, not metres)."""
    import ifcopenshell.util.unit as uu

    for unit in f.by_type("IfcSIUnit"):
        if unit.UnitType == "LENGTHUNIT" and unit.Name != "METRE":
            raise InputError(f"{path}: #{unit.id()} IfcSIUnit: unknown length unit name {unit.Name!r} "
                             "(expected METRE, with an optional prefix such as MILLI)")
    try:
        scale = uu.calculate_unit_scale(f)
    except Exception as exc:  # ifcopenshell fails inside on unknown names (AttributeError, KeyError, ...)
        raise InputError(f"{path}: the project's length unit cannot be converted to metres "
                         f"({type(exc).__name__}: {exc})") from None
    if not (isinstance(scale, int | float) and math.isfinite(scale) and scale > 0):
        raise InputError(f"{path}: the project's length unit gives the scale {scale!r} to metres")


def has_body(product, cache: dict | None = None) -> bool:
    """True when the product has a shape representation in a 'Model' context with a body identifier.
    ``cache`` (representation id -> bool) saves work when products share representations."""
    shape = getattr(product, "Representation", None)
    if shape is None or not shape.is_a("IfcProductDefinitionShape"):
        return False
    for rep in shape.Representations or ():
        key = rep.id()
        found = cache.get(key) if cache is not None else None
        if found is None:
            ctx = rep.ContextOfItems
            ctx_type = getattr(ctx, "ContextType", None) or getattr(getattr(ctx, "ParentContext", None),
                                                                     "ContextType", None)
            found = ctx_type == "Model" and rep.RepresentationIdentifier in BODY_IDENTIFIERS \
                and bool(rep.Items)
            if cache is not None:
                cache[key] = found
        if found:
            return True
    return False


def storey_of(product) -> str | None:
    """Name of the IfcBuildingStorey that contains the product (through its spatial containers)."""
    import ifcopenshell.util.element as ue

    c = ue.get_container(product)
    while c is not None and not c.is_a("IfcBuildingStorey"):
        c = ue.get_aggregate(c) or ue.get_container(c)
    return (c.Name or f"#{c.id()}") if c is not None else None


def list_storeys(f, scale: float | None = None) -> list[tuple[str, float]]:
    """(name, elevation m) of every storey, lowest first; ``scale``: the file's length unit in metres."""
    import ifcopenshell.util.unit as uu

    scale = uu.calculate_unit_scale(f) if scale is None else scale
    out = [(s.Name or f"#{s.id()}", float(s.Elevation or 0.0) * scale)
           for s in f.by_type("IfcBuildingStorey")]
    return sorted(out, key=lambda s: s[1])


class SpatialIndex:
    """Spatial structure of a file: each product's collection-level container and storey name.

    Containment and aggregation are read once from the relationship entities (one pass over
    IfcRelContainedInSpatialStructure and IfcRelAggregates), not per product."""

    def __init__(self, f):
        import ifcopenshell.util.unit as uu

        self.f = f
        self.scale = uu.calculate_unit_scale(f)
        self.nodes: dict[str, SpatialNode] = {}
        self._node_of: dict[int, str | None] = {}
        self._container: dict[int, object] = {}  # element id -> spatial structure element
        self._aggregate: dict[int, object] = {}  # part id -> whole
        for rel in f.by_type("IfcRelContainedInSpatialStructure"):
            structure = rel.RelatingStructure
            for e in rel.RelatedElements or ():
                self._container.setdefault(e.id(), structure)
        for rel in f.by_type("IfcRelAggregates"):
            whole = rel.RelatingObject
            for e in rel.RelatedObjects or ():
                self._aggregate.setdefault(e.id(), whole)

    def node_for(self, spatial) -> str | None:
        """GlobalId of the collection-level node for a spatial element (IfcSpace -> its storey)."""
        if spatial is None:
            return None
        key = spatial.id()
        try:
            return self._node_of[key]
        except KeyError:
            pass
        self._node_of[key] = None  # guards against cycles in broken files
        parent = self._aggregate.get(key) or self._container.get(key)
        parent_guid = self.node_for(parent) if parent is not None and parent.id() != key else None
        if any(spatial.is_a(c) for c in COLLECTION_CLASSES):
            elev = getattr(spatial, "Elevation", None) if spatial.is_a("IfcBuildingStorey") else None
            name = spatial.Name or getattr(spatial, "LongName", None) or f"{spatial.is_a()} #{spatial.id()}"
            self.nodes[spatial.GlobalId] = SpatialNode(spatial.GlobalId, spatial.is_a(), name, parent_guid,
                                                       None if elev is None else float(elev) * self.scale)
            result = spatial.GlobalId
        else:
            result = parent_guid
        self._node_of[key] = result
        return result

    def containers(self, products) -> dict[int, str | None]:
        """{STEP id: ``container_of(product)``} of many products, one lookup each for those contained
        directly (the node of each spatial structure element is found once)."""
        node_of_structure: dict[int, str | None] = {}  # id() of the structure's wrapper -> node
        for structure in {id(s): s for s in self._container.values()}.values():
            node_of_structure[id(structure)] = self.node_for(structure)
        container, out = self._container, {}
        for p in products:
            pid = p.id()
            structure = container.get(pid)
            out[pid] = node_of_structure[id(structure)] if structure is not None else self.container_of(p)
        return out

    def container_of(self, product) -> str | None:
        """The product's nearest collection-level node (through containment and aggregation)."""
        c = self._container.get(product.id())
        if c is not None:  # the common case: contained directly
            return self.node_for(c)
        x, seen = product, set()
        while x is not None and x.id() not in seen:
            seen.add(x.id())
            c = self._container.get(x.id())
            if c is not None:
                return self.node_for(c)
            agg = self._aggregate.get(x.id())
            if agg is not None and (agg.is_a("IfcSpatialStructureElement") or agg.is_a("IfcSpatialElement")
                                    or agg.is_a("IfcProject")):
                return self.node_for(agg)
            x = agg
        return None

    def storey_node(self, node_guid: str | None) -> SpatialNode | None:
        """The storey at or above a node, None when the node is above storey level."""
        while node_guid is not None:
            node = self.nodes[node_guid]
            if node.ifc_class == "IfcBuildingStorey":
                return node
            node_guid = node.parent
        return None

    def storey_name(self, node_guid: str | None) -> str | None:
        node = self.storey_node(node_guid)
        return node.name if node else None

    def storey_guid(self, node_guid: str | None) -> str | None:
        node = self.storey_node(node_guid)
        return node.guid if node else None


def georeference(f, scale: float | None = None) -> dict:
    """Georeferencing as the file states it: IfcMapConversion (IFC4+) and the site's reference
    latitude/longitude/elevation. Lengths in metres; empty when the file says nothing."""
    import ifcopenshell.util.unit as uu

    out: dict = {}
    scale = uu.calculate_unit_scale(f) if scale is None else scale
    for mc in _by_type(f, "IfcMapConversion")[:1]:
        out["map_conversion"] = {
            "eastings": float(mc.Eastings) * scale, "northings": float(mc.Northings) * scale,
            "orthogonal_height": float(mc.OrthogonalHeight) * scale,
            "x_axis_abscissa": float(mc.XAxisAbscissa or 1.0),
            "x_axis_ordinate": float(mc.XAxisOrdinate or 0.0),
            "scale": float(mc.Scale or 1.0), "target_crs": getattr(mc.TargetCRS, "Name", None)}
    for site in f.by_type("IfcSite")[:1]:
        if site.RefLatitude and site.RefLongitude:
            out["site_reference"] = {"latitude_deg": _dms_deg(site.RefLatitude),
                                     "longitude_deg": _dms_deg(site.RefLongitude),
                                     "elevation": float(site.RefElevation or 0.0) * scale}
    return out


def _dms_deg(compound) -> float:
    """IfcCompoundPlaneAngleMeasure (degrees, minutes, seconds, millionths of a second) in degrees."""
    d, m, s, us = (list(compound) + [0, 0, 0, 0])[:4]
    return d + m / 60 + s / 3600 + us / 3.6e9


def _by_type(f, ifc_class: str, include_subtypes: bool = True) -> list:
    """Instances of a class, empty when the file's schema has no such class."""
    try:
        return f.by_type(ifc_class, include_subtypes=include_subtypes)
    except RuntimeError:
        return []


_ENTITY_HEAD = re.compile(rb"=\s*(IFC[A-Z0-9_]+)\s*\(")


def _placeholder_types(data: bytes) -> set[str]:
    """Entity types (upper case) of the STEP instances in ``data`` with a ``*`` argument: each ``*``
    between '(' or ',' and ',' or ')' (whitespace allowed), typed by the nearest ``=IFCTYPE(`` before it.
    A ``*`` inside a string only adds a candidate type (the caller checks each instance exactly)."""
    types, pos = set(), data.find(b"*")
    while pos >= 0:
        before, after = data[max(0, pos - 8):pos].rstrip(), data[pos + 1:pos + 9].lstrip()
        if before[-1:] in (b"(", b",") and after[:1] in (b",", b")"):
            eq = data.rfind(b"=", 0, pos)
            while eq >= 0:
                m = _ENTITY_HEAD.match(data, eq)
                if m:
                    types.add(m.group(1).decode())
                    break
                eq = data.rfind(b"=", 0, eq)
        pos = data.find(b"*", pos + 1)
    return types



def repair_derived_placeholders(f, path=None) -> dict[str, int]:
    """Unset, in memory, attributes written as '*' (derived) where the schema expects a value.

    Some exporters (Renga 2.2) write ``IFCARBITRARYCLOSEDPROFILEDEF(.AREA.,*,#86)``; ifcopenshell 0.9's
    geometry kernel then fails with "Requested type <string> does not match actual type <derived>"
    (83 of House.ifc's 134 body products); no geometry setting avoids it (each boolean setting of
    ifcopenshell.geom.settings toggled on a failing slab: all still fail). Python reads such an
    attribute as None; writing None back
    stores '$', which is what the schema allows. ``path`` (the file's text) narrows the scan to the
    entity types that have a '*' at all. Returns {IFC class: attributes changed}; the file on disk is
    not touched.
    """
    if path is not None:
        types = _placeholder_types(Path(path).read_bytes())
        candidates = [e for t in sorted(types) for e in _by_type(f, t, include_subtypes=False)]
    else:
        candidates = f
    changed: dict[str, int] = {}
    for entity in candidates:
        text = str(entity)
        if "*" not in text:
            continue
        derived = entity.declaration.derived()
        for i, arg in enumerate(_step_arguments(text)):
            if arg == "*" and i < len(derived) and not derived[i]:
                entity[i] = None
                changed[entity.is_a()] = changed.get(entity.is_a(), 0) + 1
    return {k: v for k, v in changed.items() if v}


def _step_arguments(text: str) -> list[str]:
    """Top-level arguments of a STEP instance ``#1=IFCX(a,'b,c',(d,e),*)`` as stripped strings."""
    body = text[text.index("(") + 1:text.rindex(")")]
    args, depth, quoted, start = [], 0, False, 0
    for i, ch in enumerate(body):
        if ch == "'":
            quoted = not quoted
        elif not quoted:
            if ch == "(":
                depth += 1
            elif ch == ")":
                depth -= 1
            elif ch == "," and depth == 0:
                args.append(body[start:i].strip())
                start = i + 1
    args.append(body[start:].strip())
    return args


class ModelLoader:
    """Triangulate a file step by step (for progress, cancellation and modal operators).

    ``step(budget_s)`` consumes shapes from ifcopenshell's iterator for about ``budget_s`` seconds and
    returns False when every product was handled; ``finish()`` returns the BimModel.

    Per product the Python work is kept to a few attribute reads (by index, not by name): which products
    have a body is decided once per IfcProductDefinitionShape (types share one), each shape from the
    iterator is recorded as (STEP id, GlobalId, geometry id, placement) and the ElementMesh list is built
    once in ``finish()``, with one (N, 4, 4) placement array.
    """

    def __init__(self, path, exclude_classes=DEFAULT_EXCLUDE, storeys=None, threads: int | None = None,
                 ifc_file=None, repair: bool = True):
        t0 = time.perf_counter()
        self.path = Path(path)
        self.f = ifc_file if ifc_file is not None else open_ifc(self.path)
        self.repair = repair
        self.threads = threads or multiprocessing.cpu_count()
        exclude = tuple(exclude_classes or ())
        index = SpatialIndex(self.f)
        products, without_body = select_body_products(self.f, exclude)
        self.container = index.containers(products)
        storey_of_node = {c: index.storey_name(c) for c in set(self.container.values())}
        self.storey = {pid: storey_of_node[c] for pid, c in self.container.items()}
        if storeys:
            wanted = set(storeys)
            storey_nodes = [n for n in index.nodes.values() if n.ifc_class == "IfcBuildingStorey"]
            unknown = wanted - {n.name for n in storey_nodes} - {n.guid for n in storey_nodes}
            if unknown:
                raise InputError(f"{self.path}: no storey named {sorted(unknown)} "
                                 f"(storeys: {sorted(n.name for n in storey_nodes)})")
            products = [p for p in products if self.storey[p.id()] in wanted
                        or index.storey_guid(self.container[p.id()]) in wanted]
        self.products = products
        for p in self.f.by_type("IfcProject"):
            index.node_for(p)
        self.model = BimModel(self.path, self.f.schema_identifier, [], list_storeys(self.f, index.scale),
                              n_with_representation=len(products), without_body=without_body,
                              spatial=index.nodes, georef=georeference(self.f, index.scale))
        if not products:
            what = f" on storeys {list(storeys)}" if storeys else ""
            raise GeometryError(f"{self.path}: no products with a body representation{what} "
                                f"({len(without_body)} products with other representations only)")
        if repair and ifc_file is None:  # never edit a file someone else (Bonsai) has open
            self.model.repaired_attributes = repair_derived_placeholders(self.f, self.path)
        self.model.timings_s["open"] = time.perf_counter() - t0
        self._materials: dict[str, int] = {}
        self._geometry: dict[str, tuple] = {}  # geometry id -> (verts, faces, material ids, representation)
        self._shapes: list[tuple] = []  # see _add
        self._empty: set[str] = set()  # geometry ids without triangles
        self._n_empty = 0  # shapes of those (handled, not triangulated)
        self._pending = list(products)
        self._iterator = None
        self._t_geom = 0.0

    @property
    def total(self) -> int:
        return len(self.products)

    @property
    def done(self) -> int:
        return len(self._shapes) + self._n_empty

    def _start(self, products) -> bool:
        import ifcopenshell.geom

        settings = ifcopenshell.geom.settings()
        settings.set("use-world-coords", False)
        settings.set("weld-vertices", True)
        self._settings = settings
        self._iterator = ifcopenshell.geom.iterator(settings, self.f, self.threads, include=products)
        return bool(self._iterator.initialize())

    def step(self, budget_s: float = 0.05) -> bool:
        """Handle shapes for about ``budget_s`` seconds; False when finished."""
        t0 = time.perf_counter()
        if self._iterator is None:
            if not self._pending or not self._start(self._pending):
                return self._next_round()
            self._add(self._iterator.get())
        it, add, clock = self._iterator, self._add, time.perf_counter
        while clock() - t0 < budget_s:
            for _ in range(64):  # check the clock every 64 shapes
                if not it.next():
                    self._t_geom += clock() - t0
                    return self._next_round()
                add(it.get())
        self._t_geom += clock() - t0
        return True

    def _next_round(self) -> bool:
        self._iterator, self._pending = None, []
        return False

    def _material_index(self, m) -> int:
        try:
            style = self.f.by_id(m.instance_id())
            key = f"#{style.id()}"
            name = getattr(style, "Name", None) or m.name
            style_id = style.id()
        except Exception:  # default materials have no instance in the file
            key, name, style_id = m.name, m.name, None
        if key not in self._materials:
            self._materials[key] = len(self.model.materials)
            rgb = list(m.diffuse.components)[:3] if m.diffuse is not None else [0.8, 0.8, 0.8]
            t = m.transparency
            alpha = 1.0 - (t if t == t else 0.0)
            self.model.materials.append({"name": name, "rgba": [*rgb, alpha], "style_id": style_id})
        return self._materials[key]

    def _canonical_materials(self) -> dict[str, tuple]:
        """Materials in style order (STEP id, then name), the geometries' face ids remapped to it: the
        iterator's threads meet materials in a varying order, and material indices must not vary."""
        mats = self.model.materials
        order = sorted(range(len(mats)), key=lambda i: (mats[i]["style_id"] is None, mats[i]["style_id"] or 0,
                                                        mats[i]["name"]))
        new_index = np.empty(len(mats) + 1, dtype=np.int32)
        new_index[order] = np.arange(len(mats), dtype=np.int32)
        new_index[-1] = -1  # "no material" stays -1
        self.model.materials[:] = [mats[i] for i in order]
        self._materials = {k: int(new_index[v]) for k, v in self._materials.items()}
        return {gid: (v, f, new_index[ids], rep) for gid, (v, f, ids, rep) in self._geometry.items()}

    def _geometry_arrays(self, g) -> tuple:
        verts = np.frombuffer(g.verts_buffer, dtype=np.float64).reshape(-1, 3)
        faces = np.frombuffer(g.faces_buffer, dtype=np.int32).reshape(-1, 3)
        mat_map = np.asarray([self._material_index(m) for m in g.materials] + [-1], dtype=np.int32)
        mids = np.frombuffer(g.material_ids_buffer, dtype=np.int32)
        if len(mids) == len(faces):
            mat_ids = mat_map[np.where((mids >= 0) & (mids < len(mat_map) - 1), mids, -1)]
        else:
            mat_ids = np.full(len(faces), -1, dtype=np.int32)
        return verts, faces, mat_ids, _representation_key(g.id)

    def _add(self, shape) -> None:
        """Record one shape: (STEP id, GlobalId, geometry id, placement, class, name); a geometry's arrays
        are read the first time its id comes (products mapping one representation share it)."""
        g = shape.geometry
        gid = g.id
        if gid not in self._geometry:
            self._geometry[gid] = self._geometry_arrays(g)
            if not len(self._geometry[gid][1]):
                self._empty.add(gid)
        if gid in self._empty:
            self._n_empty += 1
            return
        try:
            placement = shape.transformation_buffer  # 16 float64, column-major (ifcopenshell >= 0.8)
        except AttributeError:
            placement = np.asarray(shape.transformation.matrix, dtype=np.float64).tobytes()
        self._shapes.append((shape.id, shape.guid, gid, placement, shape.type, shape.name))

    def finish(self) -> BimModel:
        done = {s[0] for s in self._shapes}
        for p in self.products if len(done) < len(self.products) else ():
            if p.id() not in done:
                self.model.failures.append({"guid": p.GlobalId, "ifc_class": p.is_a(), "name": p[2] or "",
                                            "reason": _failure_reason(p)})
        self.model.timings_s["triangulate"] = self._t_geom
        # The multithreaded iterator yields shapes in a varying order: order by STEP id so element indices
        # (maps, element ids in views) are the same on every run.
        shapes = sorted(self._shapes, key=lambda s: s[0])
        # Placements: 16 float64 per shape, column-major, so M[i] is the transpose of the 4x4 reshape.
        M = np.frombuffer(b"".join(s[3] for s in shapes), dtype=np.float64).reshape(-1, 4, 4)
        M = np.ascontiguousarray(M.transpose(0, 2, 1))
        storey, container, geometry = self.storey, self.container, self._canonical_materials()
        self.model.placements = M
        self.model.meshes[:] = [
            ElementMesh(Element(i, guid, ifc_class, name or "", storey.get(sid), sid, container.get(sid)),
                        verts, faces, m, rep, mat_ids, gid)
            for i, ((sid, guid, gid, _, ifc_class, name), m) in enumerate(zip(shapes, M, strict=True))
            for verts, faces, mat_ids, rep in (geometry[gid],)]
        if not self.model.meshes:
            raise GeometryError(f"{self.path}: none of the {self.total} products with a body representation "
                                "could be triangulated (first reason: "
                                f"{self.model.failures[0]['reason'] if self.model.failures else 'none'})")
        return self.model


def select_body_products(f, exclude=DEFAULT_EXCLUDE) -> tuple[list, list[dict]]:
    """(products with a body representation, not of an ``exclude`` class; the products with a
    representation but no body, as dicts). Decided once per IfcProductDefinitionShape (types share
    one); the representation is read by attribute index."""
    excluded = {e.id() for c in exclude for e in _by_type(f, c)}
    rep_at = _attribute_index(f, "IfcProduct", "Representation")
    products, without_body, body_of_shape, rep_cache = [], [], {}, {}
    for p in f.by_type("IfcProduct"):
        shape = p.get_argument(rep_at)
        if shape is None or (excluded and p.id() in excluded):
            continue
        sid = shape.id()
        body = body_of_shape.get(sid)
        if body is None:
            body = body_of_shape[sid] = has_body(p, rep_cache)
        if body:
            products.append(p)
        else:
            without_body.append({"guid": p.GlobalId, "ifc_class": p.is_a(), "name": p.Name or "",
                                 "representations": [r.RepresentationIdentifier for r in
                                                     shape.Representations or ()]})
    return products, without_body


def _attribute_index(f, entity: str, attribute: str) -> int:
    import ifcopenshell.ifcopenshell_wrapper as w

    return w.schema_by_name(f.schema).declaration_by_name(entity).attribute_index(attribute)


def load_model(path, exclude_classes=DEFAULT_EXCLUDE, storeys=None, world_coords: bool = False,
               threads: int | None = None, progress: ProgressFn = no_progress,
               cancelled: CancelFn | None = None, ifc_file=None, repair: bool = True) -> BimModel:
    """Triangulate every product with a body representation (see the module docstring).

    ``world_coords=True`` bakes each placement into its vertices (matrix identity, no sharing);
    the default keeps vertices local with the placement in ``matrix``.
    """
    loader = ModelLoader(path, exclude_classes, storeys, threads, ifc_file, repair)
    progress(0, loader.total, "triangulating")
    while loader.step():
        check_cancel(cancelled)
        progress(loader.done, loader.total, "triangulating")
    model = loader.finish()
    progress(loader.total, loader.total, "triangulated")
    if world_coords:
        for m in model.meshes:
            m.vertices, m.matrix = m.world_vertices(), np.eye(4)
    return model


def _representation_key(geometry_id: str) -> int:
    """ifcopenshell geometry ids look like '355-world-coords' or '355'; the leading number is the
    representation's STEP id, shared between products that map the same representation."""
    head = str(geometry_id).split("-", 1)[0]
    return int(head) if head.isdigit() else hash(geometry_id)


def _failure_reason(product) -> str:
    import ifcopenshell.geom

    try:
        shape = ifcopenshell.geom.create_shape(ifcopenshell.geom.settings(), product)
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}".strip()
    if shape is None or not len(shape.geometry.faces):
        return "representation produced no triangles"
    return "skipped by the geometry iterator"


def merged_arrays(meshes: list[ElementMesh], origin=None, matrices: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``meshes`` as one triangle soup in world coordinates minus ``origin`` (metres): vertices (V, 3)
    float64, faces (F, 3) int32, owner (F,) int32 (position in ``meshes`` of each face's mesh) and
    material ids (F,). Vertices and faces keep the order of ``meshes``; the placements are applied with
    one numpy operation per distinct geometry (meshes sharing their vertex, face and material arrays, as
    products mapping one representation do). ``matrices``: the meshes' placements stacked, if known."""
    n = len(meshes)
    nv = np.fromiter((len(m.vertices) for m in meshes), dtype=np.int64, count=n)
    nf = np.fromiter((len(m.faces) for m in meshes), dtype=np.int64, count=n)
    voff = np.concatenate([[0], np.cumsum(nv)[:-1]]).astype(np.int64)
    foff = np.concatenate([[0], np.cumsum(nf)[:-1]]).astype(np.int64)
    V = np.empty((int(nv.sum()), 3), dtype=np.float64)
    F = np.empty((int(nf.sum()), 3), dtype=np.int32)
    owner = np.empty(len(F), dtype=np.int32)
    mats = np.empty(len(F), dtype=np.int32)
    if matrices is None:
        matrices = np.stack([m.matrix for m in meshes]) if n else np.zeros((0, 4, 4))
    M = matrices
    shift = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    groups: dict[tuple, list[int]] = {}  # meshes of one geometry share their arrays (ModelLoader)
    for i, m in enumerate(meshes):
        groups.setdefault((id(m.vertices), id(m.faces), id(m.material_ids)), []).append(i)
    for idx in groups.values():
        idx = np.asarray(idx, dtype=np.int64)
        first = meshes[idx[0]]
        v, f = first.vertices, first.faces
        w = np.einsum("nij,kj->nki", M[idx, :3, :3], v) + (M[idx, None, :3, 3] - shift)
        V[(voff[idx][:, None] + np.arange(len(v))).ravel()] = w.reshape(-1, 3)
        rows = (foff[idx][:, None] + np.arange(len(f))).ravel()
        F[rows] = (f[None].astype(np.int64) + voff[idx][:, None, None]).reshape(-1, 3)
        owner[rows] = np.repeat(idx, len(f))
        mats[rows] = np.tile(first.material_ids, len(idx))
    return V, F, owner, mats
