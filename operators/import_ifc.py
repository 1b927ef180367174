"""File › Import › IFC (BIMLoc): one object per IFC product, in collections by project › site › building ›
storey, meshes shared by representation, materials shared by surface style.

The work is an ``ImportSession`` whose ``step()`` does a slice of it (triangulate a batch of products,
build a batch of datablocks) and returns False when done: ``execute`` loops over it, the modal operator
calls it on timer events (Esc cancels), and tests call it directly (the bpy module has no event loop).
Nothing touches the scene until the last step links what was built; a failure or a cancel removes
what was built. Re-importing a file updates objects in place, matched by ``ifc_guid``.
"""

from __future__ import annotations

import gc
import hashlib
import importlib
import json
import sys
import time
from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty
from bpy_extras.io_utils import ImportHelper
from mathutils import Matrix

from ..bimloc_addon.bim.model import (
    DEFAULT_EXCLUDE,
    ModelLoader,
    geometry_index,
    merged_arrays,
    require_ifcopenshell,
)
from ..bimloc_addon.bim.report import import_report
from ..bimloc_addon.errors import BimlocError, Cancelled
from ..bimloc_addon.progress import ProgressFn, no_progress
from ..panels.state import set_step_state
from . import convert, id_order

FAR_M = 1000.0  # coordinates beyond this get a false origin (float32 keeps ~0.06 mm at 1 km)
BUILD_BATCH = 250  # objects built between two looks at the clock
STEP_BUDGET_S = 0.1  # seconds of work per step (modal operator: the UI stays responsive)
ELEMENT_ATTRIBUTE = "ifc_element"  # merged meshes: INT face attribute, index into the object's ifc_guids


def _split(text: str) -> list[str]:
    return [t.strip() for t in (text or "").split(",") if t.strip()]


def bonsai_ifc_file(path: Path):
    """The ifcopenshell file Bonsai has open when it is ``path``, else None."""
    for name in list(sys.modules):
        if name == "bonsai" or (name.endswith(".bonsai") and name.startswith("bl_ext.")):
            try:
                tool = importlib.import_module(f"{name}.tool")
                ifc, open_path = tool.Ifc.get(), tool.Ifc.get_path()
            except Exception:  # Bonsai present but not in a state we understand: read our own copy
                return None
            if ifc is not None and open_path and \
                    Path(bpy.path.abspath(open_path)).resolve() == path.resolve():
                return ifc
    return None


class ImportSession:
    """One IFC import into ``scene``, done in steps.

    Blender's per-object cost is the floor for one object per product, so everything else is batched:
    placements for all objects in one numpy operation before the build, one mesh per geometry built with
    ``foreach_set`` from one buffer, meshes and then objects created in a tight loop in the order Blender
    inserts cheaply (``id_order``: ~11 us an object instead of 75-170 us in name order), each linked
    at once to its collection when that is new (not in the scene until the link step), matrices set
    per collection with ``foreach_set`` when linking, and no per-object lookups in Blender
    (``users_collection`` scans every collection): re-import matches objects by GlobalId from one pass
    over the collections.
    """

    def __init__(self, scene, filepath, skip_classes=DEFAULT_EXCLUDE, storeys=(), merge_per_storey=False,
                 threads: int | None = None, progress: ProgressFn = no_progress):
        self.scene = scene
        self.path = Path(bpy.path.abspath(str(filepath)))
        self.skip_classes, self.storeys = tuple(skip_classes), tuple(storeys)
        self.merge_per_storey, self.threads, self.progress = merge_per_storey, threads, progress
        self.notes: list[str] = []
        self.report: dict | None = None
        self.loader: ModelLoader | None = None
        self.model = None
        self._stage = "open"
        self._new: list = []  # datablocks created by this session
        self._todo: list = []  # what to build, in build order: element mesh indices, or storey groups
        self._n_meshes = 0  # per product: the first _n_meshes items of _todo are meshes, then objects
        self._next = 0  # index of the next item of _todo to build
        self._built: list = []  # merged: (guid, object or None when an existing one is updated, mesh, item)
        self._t0 = time.perf_counter()
        self.timings_s: dict[str, float] = {}  # wall seconds from the start to the end of each stage
        self.cpu_s: dict[str, float] = {}  # CPU seconds (all threads) spent in each stage

    # --- stepping -----------------------------------------------------------------------------------
    def step(self) -> bool:
        """Do the next slice of work; False when finished. Raises BimlocError (after cleaning up)."""
        stage, c0 = self._stage, time.process_time()
        collecting = gc.isenabled()
        gc.disable()  # tens of thousands of objects kept alive: no cyclic-GC passes over them mid-step
        try:
            return getattr(self, f"_step_{stage}")()
        except BaseException:
            self.cancel()
            raise
        finally:
            if collecting:
                gc.enable()
            self.cpu_s[stage] = self.cpu_s.get(stage, 0.0) + time.process_time() - c0
            if self.report is not None and stage == "link":
                self.report["cpu_s"] = dict(self.cpu_s)

    def run(self, cancelled=None) -> dict:
        while self.step():
            if cancelled is not None and cancelled():
                self.cancel()
                raise Cancelled(f"{self.path}: import cancelled; the scene is unchanged")
        return self.report

    def cancel(self) -> None:
        """Remove every datablock this session created (the scene was not touched yet)."""
        if self._stage == "done":
            return
        alive = []
        for block in self._new:
            try:
                block.name  # noqa: B018 - raises ReferenceError when already removed with its owner
                alive.append(block)
            except ReferenceError:
                pass
        if alive:
            bpy.data.batch_remove(alive)
        self._new.clear()
        self._stage = "cancelled"

    def _track(self, block):
        self._new.append(block)
        return block

    def _step_open(self) -> bool:
        require_ifcopenshell()
        shared = bonsai_ifc_file(self.path) if self.path.exists() else None
        if shared is not None:
            self.notes.append("Bonsai has this file open: read its loaded model (nothing repaired in it)")
        self.loader = ModelLoader(self.path, self.skip_classes, self.storeys or None, self.threads,
                                  ifc_file=shared)
        self.progress(0, self.loader.total, "triangulating")
        self._stage = "triangulate"
        return True

    def _step_triangulate(self) -> bool:
        if self.loader.step(budget_s=STEP_BUDGET_S):
            self.progress(self.loader.done, self.loader.total, "triangulating")
            return True
        self.model = self.loader.finish()
        self.timings_s["triangulate"] = time.perf_counter() - self._t0
        self._prepare()
        self._stage = "build"
        return True

    def _step_build(self) -> bool:
        t0 = time.perf_counter()
        n = len(self._todo)
        while self._next < n and time.perf_counter() - t0 < STEP_BUDGET_S:
            start = self._next
            end = min(n if start >= self._n_meshes else self._n_meshes, start + BUILD_BATCH)
            if self.merge_per_storey:
                for item in self._todo[start:end]:
                    self._build_merged(item)
            elif start < self._n_meshes:
                self._build_meshes(start, end)
            else:
                self._build_objects(start, end)
            self._next = end
        self.progress(self._next, n, "building objects")
        if self._next == n:
            self._stage = "link"
            self.timings_s["build"] = time.perf_counter() - self._t0
        return True

    def _step_link(self) -> bool:
        self._link()
        self._stage = "done"
        self.timings_s["total"] = time.perf_counter() - self._t0
        return False

    # --- building -----------------------------------------------------------------------------------
    def _prepare(self) -> None:
        """False origin, materials, every object's Blender matrix (or the merged triangle soup), and the
        build order."""
        model = self.model
        M = model.placements if model.placements is not None else model.matrices()  # fresh from the loader
        styles = {m.get("ifc_style"): m for m in bpy.data.materials if m.get("ifc_style")}
        self.materials = [self._material(m, styles) for m in model.materials]
        self._existing = {}
        for o in bpy.data.objects:
            guid = o.get("ifc_guid")
            if guid:
                self._existing[guid] = o
        self._meshes: dict[str, object] = {}
        self._reusable_meshes: dict[str, list] = {}  # content digest -> meshes of earlier imports
        for me in bpy.data.meshes:
            key = me.get("ifc_geometry")
            if key:
                self._reusable_meshes.setdefault(key, []).append(me)
        self._collections = self._spatial_collections()
        if self.merge_per_storey:
            self._prepare_merged(M)
            return
        self.origin = self._false_origin(*model.world_bounds(M))
        # Far-off local coordinates are re-centred per geometry (the offset goes into the placement).
        first, which = geometry_index(model.meshes)
        self._offsets: dict[str, np.ndarray] = {}
        for i in first:
            v = model.meshes[i].vertices
            far = len(v) and np.abs(v).max() > FAR_M
            self._offsets[model.meshes[i].geometry_id] = np.round((v.min(0) + v.max(0)) / 2.0) if far \
                else np.zeros(3)
        T = M.copy()
        offsets = np.stack(list(self._offsets.values()))[which]
        if offsets.any():
            T[:, :3, 3] += np.matmul(T[:, :3, :3], offsets[:, :, None])[:, :, 0]
        T[:, :3, 3] -= self.origin
        self._matrices = T  # (N, 4, 4) Blender world matrices of the element meshes
        self._plan_object_build()

    def _plan_object_build(self) -> None:
        """Unique object and mesh names (as Blender would make them), and the build order: the meshes
        to create, then the objects, each in the order Blender inserts cheaply (see id_order)."""
        meshes = self.model.meshes
        object_names, mesh_names_taken = (id_order.local_names(bpy.data.objects),
                                          id_order.local_names(bpy.data.meshes))
        wanted = [f"{el.ifc_class}/{el.name or el.guid}" for el in (em.element for em in meshes)]
        keys = id_order.order_keys(wanted)
        by_name = sorted(range(len(meshes)), key=keys.__getitem__)  # repeats get .001… in name order
        self._names = [""] * len(meshes)  # objects updated in place keep theirs
        new = [] if self._existing else by_name  # (a first import: every object is new)
        for i in by_name if self._existing else ():
            obj = self._existing.get(meshes[i].element.guid)
            if obj is None:
                new.append(i)
            else:
                self._names[i] = obj.name
        for i, name in zip(new, id_order.unique_names([wanted[i] for i in new], object_names), strict=True):
            self._names[i] = name
        first_user: dict[str, int] = {}  # geometry -> its user with the first name: the mesh's name
        for i in by_name:
            first_user.setdefault(meshes[i].geometry_id, i)
        geometry_users = list(first_user.values())
        mesh_names = id_order.unique_names([self._names[i] for i in geometry_users], mesh_names_taken)
        self._mesh_names = dict(zip(geometry_users, mesh_names, strict=True))
        self._updated = [i for i in range(len(meshes)) if meshes[i].element.guid in self._existing] \
            if self._existing else []
        mesh_order = id_order.creation_order(mesh_names, mesh_names_taken)
        object_order = id_order.creation_order([self._names[i] for i in new], object_names)
        self._todo = [geometry_users[k] for k in mesh_order] + [new[k] for k in object_order]
        self._n_meshes = len(mesh_order)
        # New objects go straight into the collections this session creates (not in the scene yet);
        # those for collections of an earlier import wait for the link step.
        self._fresh = {id(c): (c, [], c.objects.link) for c in self._collections.values()
                       if c.as_pointer() in self._new_collections}  # id(): the wrappers in _link_to
        self._link_later: list[tuple] = []  # (object, element mesh index)
        self._link_to = [self._collections.get(em.element.container, self._root) for em in meshes]

    def _false_origin(self, lo, hi) -> np.ndarray:
        """The scene's false origin, else one for these world bounds (metres): whole metres near the
        centre on each axis whose coordinates exceed FAR_M, zero on the others."""
        scene_origin = self.scene.get("bimloc_false_origin")
        if scene_origin is not None:
            return np.asarray(scene_origin, dtype=np.float64)
        far = np.maximum(np.abs(lo), np.abs(hi)) > FAR_M
        return np.where(far, np.round((lo + hi) / 2.0), 0.0)

    def _prepare_merged(self, M) -> None:
        """One triangle soup for the whole model in world coordinates, in group order (one numpy
        operation per geometry); each storey's mesh is then a slice of it."""
        groups: dict[str | None, list] = {}
        group_of: dict[str | None, str | None] = {}
        order: list[int] = []
        for i, em in enumerate(self.model.meshes):
            c = em.element.container
            key = group_of.get(c, "?")
            if key == "?":
                key = group_of[c] = self._storey_or_container(c)
            groups.setdefault(key, []).append(i)
        for idx in groups.values():
            order.extend(idx)
        meshes = self.model.meshes
        ordered = [meshes[i] for i in order]
        V, F, O, Mt = merged_arrays(ordered, None, M[np.asarray(order, dtype=np.int64)])
        self.origin = self._false_origin(V.min(0), V.max(0)) if len(V) else self._false_origin(0, 0)
        self._soup = V, F, O, Mt
        nv = np.fromiter((len(em.vertices) for em in ordered), dtype=np.int64, count=len(ordered))
        nf = np.fromiter((len(em.faces) for em in ordered), dtype=np.int64, count=len(ordered))
        v_end, f_end = np.concatenate([[0], np.cumsum(nv)]), np.concatenate([[0], np.cumsum(nf)])
        self._todo, e = [], 0
        for key, idx in groups.items():
            n = len(idx)
            ems = ordered[e:e + n]
            self._todo.append((key, ems, (int(v_end[e]), int(v_end[e + n]), int(f_end[e]), int(f_end[e + n]),
                                          e)))
            e += n

    def _build_meshes(self, start: int, end: int) -> None:
        meshes = self.model.meshes
        for i in self._todo[start:end]:
            em = meshes[i]
            self._meshes[em.geometry_id] = self._mesh(em, self._mesh_names[i])

    def _build_objects(self, start: int, end: int) -> None:
        """New objects for ``_todo[start:end]``, with their IFC properties, linked to their collection
        when this session created it (their matrices are set when linking, see _link_objects)."""
        meshes, names, mesh_of, link_to, fresh = (self.model.meshes, self._names, self._meshes,
                                                  self._link_to, self._fresh)
        new_object, track, later, path = bpy.data.objects.new, self._new.append, self._link_later, \
            str(self.path)
        for i in self._todo[start:end]:
            em = meshes[i]
            el = em.element
            obj = new_object(names[i], mesh_of[em.geometry_id])
            track(obj)
            obj["ifc_guid"] = el.guid
            obj["ifc_class"] = el.ifc_class
            obj["ifc_name"] = el.name
            obj["ifc_storey"] = el.storey or ""
            obj["ifc_file"] = path
            entry = fresh.get(id(link_to[i]))
            if entry is None:
                later.append((obj, i))
            else:
                entry[2](obj)
                entry[1].append(i)

    def _build_merged(self, item) -> None:
        guid, mesh, props = self._merged_mesh(*item)
        item = item[:2]
        obj = None
        if guid not in self._existing:
            obj = self._track(bpy.data.objects.new(props["ifc_name"] + " (merged)", mesh))
            for k, v in props.items():
                obj[k] = v
        self._built.append((guid, obj, mesh, item))

    def _material(self, m: dict, styles: dict):
        key = f"{m['name']}|{','.join(f'{c:.4f}' for c in m['rgba'])}"
        mat = styles.get(key)
        if mat is None:
            mat = styles[key] = self._track(convert.new_material(m["name"], m["rgba"]))
            mat["ifc_style"] = key
        return mat

    def _mesh(self, em, name: str):
        """One mesh per geometry, minus its far-off offset (see _prepare), named after its first user
        (created in name order too). A mesh of an earlier import with the same content (vertices,
        triangles, materials: ``ifc_geometry`` digest) is reused, so re-importing an unchanged model
        builds no meshes and reassigns no object data."""
        faces, mat_ids = em.faces, em.material_ids
        keep = _proper_triangles(faces)
        slots, slot_of = self._slots(mat_ids)
        offset = self._offsets[em.geometry_id]
        digest = hashlib.blake2b(digest_size=16)
        for part in (em.vertices, offset, faces[keep], mat_ids[keep]):
            digest.update(np.ascontiguousarray(part).tobytes())
        digest.update("|".join(self.materials[i]["ifc_style"] for i in slots).encode())
        key = digest.hexdigest()
        existing = self._existing.get(em.element.guid)
        own = existing.data if existing is not None and existing.type == "MESH" else None
        for mesh in ([own] if own is not None and own.get("ifc_geometry") == key else []) + \
                self._reusable_meshes.get(key, []):
            if convert.mesh_has_arrays(mesh, em.vertices - offset, faces[keep]):
                return mesh  # (not edited since: its vertices and triangles are still the file's)
        face_data = {"material_index": slot_of[mat_ids[keep]]} if slots else None
        mesh = self._track(convert.mesh_from_arrays(name, em.vertices, faces[keep], offset=offset,
                                                    face_data=face_data, checked=True))
        mesh["ifc_representation"] = em.representation_id
        mesh["ifc_geometry"] = key
        for s in slots:
            mesh.materials.append(self.materials[s])
        return mesh

    def _merged_mesh(self, key, ems, span) -> tuple:
        """One mesh for a storey (or a container above storeys) in world coordinates minus the false
        origin, with an INT face attribute ``ifc_element`` indexing the object's ``ifc_guids``,
        ``ifc_classes`` and ``ifc_names`` lists. ``span``: (vertex start, end, face start, end, first
        element) of the group in the model's triangle soup (see _prepare)."""
        v0, v1, f0, f1, e0 = span
        V, F, O, Mt = self._soup
        verts, faces, owner, mats = V[v0:v1] - self.origin, F[f0:f1] - v0, O[f0:f1] - e0, Mt[f0:f1]
        keep = _proper_triangles(faces)
        faces, owner, mats = faces[keep], owner[keep], mats[keep]
        slots, slot_of = self._slots(mats)
        node = self.model.spatial.get(key) if key else None
        label = node.name if node else "unplaced"
        mesh = self._track(convert.mesh_from_arrays(
            f"{label} (merged)", verts, faces,
            face_data={"material_index": slot_of[mats], ELEMENT_ATTRIBUTE: owner}, checked=True))
        for s in slots:
            mesh.materials.append(self.materials[s])
        props = self._merged_mesh_props((key, ems))
        return props["ifc_guid"], mesh, props

    def _slots(self, mat_ids):
        """Material slots used by per-face material ids: (sorted model material indices, slot per id)."""
        slots = [int(i) for i in np.unique(mat_ids) if i >= 0]
        slot_of = np.zeros(len(self.materials) + 1, dtype=np.int32)  # id -1 -> slot 0
        slot_of[slots] = np.arange(len(slots), dtype=np.int32)
        return slots, slot_of

    def _storey_or_container(self, guid):
        node = guid
        while node is not None:
            if self.model.spatial[node].ifc_class == "IfcBuildingStorey":
                return node
            node = self.model.spatial[node].parent
        return guid

    # --- linking ------------------------------------------------------------------------------------
    def _spatial_collections(self) -> dict[str, object]:
        """A collection per spatial node: an earlier import's (matched by ``ifc_guid``), else a new one,
        not linked anywhere until the link step (``_new_collections``: their pointers)."""
        existing = {c.get("ifc_guid"): c for c in bpy.data.collections if c.get("ifc_guid")}
        out, self._new_collections = {}, set()
        for guid, node in self.model.spatial.items():
            coll = existing.get(guid)
            if coll is None:
                coll = self._track(bpy.data.collections.new(f"{node.ifc_class}/{node.name}"))
                coll["ifc_guid"], coll["ifc_class"], coll["ifc_name"] = node.guid, node.ifc_class, node.name
                self._new_collections.add(coll.as_pointer())
            out[guid] = coll
        self._root = out.get(next(iter(self.model.spatial), None))  # the project's: unplaced products
        return out

    def _link(self) -> None:
        """The only step that changes the scene: collections, new objects, existing ones updated."""
        for guid, coll in self._collections.items():  # parents come before their children
            parent = self.model.spatial[guid].parent
            parent = self._collections[parent] if parent else self.scene.collection
            if coll.name not in parent.children:
                parent.children.link(coll)
        convert.set_false_origin(self.scene, self.origin)
        self.scene["bimloc_georef"] = json.dumps(self.model.georef)
        if self.merge_per_storey:
            old_meshes, built = self._link_merged(), {b[0] for b in self._built}
            created = sum(1 for b in self._built if b[1] is not None)
            updated, n_meshes = len(self._built) - created, len(self._built)
        else:
            old_meshes, built = self._link_objects(), {em.element.guid for em in self.model.meshes}
            created, updated = len(self._todo) - self._n_meshes, len(self._updated)
            n_meshes = len(self._meshes)
        unused = [me for me in {me.as_pointer(): me for me in old_meshes}.values() if me.users == 0]
        if unused:
            bpy.data.batch_remove(unused)
        path = str(self.path)
        stale = sorted(g for g, o in self._existing.items() if g not in built and o.get("ifc_file") == path)
        self.report = import_report(self.model, objects_created=created, objects_updated=updated,
                                    meshes=n_meshes, false_origin=self.origin, stale_objects=stale,
                                    notes=self.notes, timings_s=self.timings_s)
        self._new.clear()

    def _link_objects(self) -> list:
        """Per product: matrices of the objects already in new collections (one ``foreach_set`` per
        collection), the other new objects linked, existing objects updated in place; returns the meshes
        they no longer use."""
        M, meshes, scene_root = self._matrices, self.model.meshes, self.scene.collection
        for coll, items, _ in self._fresh.values():
            if items:
                convert.set_object_matrices(coll.objects, M[np.asarray(items, dtype=np.int64)])
        for obj, i in self._link_later:
            (self._link_to[i] or scene_root).objects.link(obj)
            obj.matrix_world = Matrix(M[i].tolist())
        membership = _collection_membership() if self._updated else {}
        old_meshes, path = [], str(self.path)
        for i in self._updated:  # re-import: ifc_guid is the key, unchanged
            em = meshes[i]
            el, mesh = em.element, self._meshes[em.geometry_id]
            obj = self._existing[el.guid]
            _use_mesh(obj, mesh, old_meshes)
            obj.matrix_world = Matrix(M[i].tolist())
            obj["ifc_class"], obj["ifc_name"] = el.ifc_class, el.name
            obj["ifc_storey"] = el.storey or ""
            obj["ifc_file"] = path
            _move_to(obj, self._link_to[i] or scene_root, membership)
        return old_meshes

    def _link_merged(self) -> list:
        """Merged per storey: new objects linked, existing ones updated in place; returns the meshes
        they no longer use."""
        root = self._root or self.scene.collection
        updates = any(b[1] is None for b in self._built)
        membership = _collection_membership() if updates else {}
        old_meshes = []
        for guid, obj, mesh, item in self._built:
            coll = self._collections.get(item[0], root)
            if obj is not None:
                coll.objects.link(obj)
                continue
            obj = self._existing[guid]
            _use_mesh(obj, mesh, old_meshes)
            obj.matrix_world = Matrix.Identity(4)
            for k, v in self._merged_mesh_props(item).items():
                obj[k] = v
            _move_to(obj, coll, membership)
        return old_meshes

    def _merged_mesh_props(self, item) -> dict:
        key, ems = item
        node = self.model.spatial.get(key) if key else None
        label = node.name if node else "unplaced"
        return {"ifc_guid": (node.guid if node else "unplaced") + ":merged",
                "ifc_class": node.ifc_class if node else "", "ifc_name": label,
                "ifc_storey": label if node and node.ifc_class == "IfcBuildingStorey" else "",
                "ifc_file": str(self.path), "ifc_container": key or "",
                "ifc_guids": [em.element.guid for em in ems],
                "ifc_classes": [em.element.ifc_class for em in ems],
                "ifc_names": [em.element.name for em in ems]}


def _collection_membership() -> dict[int, list]:
    """{object pointer: collections holding it} over every collection and scene collection, in one pass
    (``Object.users_collection`` scans all collections for each object)."""
    out: dict[int, list] = {}
    colls = list(bpy.data.collections) + [s.collection for s in bpy.data.scenes]
    for coll in colls:
        for o in coll.objects:
            out.setdefault(o.as_pointer(), []).append(coll)
    return out


def _use_mesh(obj, mesh, old_meshes: list) -> None:
    """Give ``obj`` the mesh ``mesh``; the one it had goes to ``old_meshes`` (removed when unused)."""
    if obj.data != mesh:
        if obj.data is not None:
            old_meshes.append(obj.data)
        obj.data = mesh


def _move_to(obj, coll, membership: dict) -> None:
    """Make ``coll`` the only collection holding ``obj`` (``membership``: see _collection_membership)."""
    now = membership.get(obj.as_pointer(), [])
    if len(now) == 1 and now[0] == coll:
        return
    for c in now:
        c.objects.unlink(obj)
    coll.objects.link(obj)


def _proper_triangles(faces: np.ndarray) -> np.ndarray:
    """Mask of triangles with three distinct vertices (Blender's validate() would drop the others)."""
    return (faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])


class BIMLOC_OT_import_ifc(bpy.types.Operator, ImportHelper):
    """Import an IFC model: one object per product, collections by storey, shared meshes and materials"""

    bl_idname = "bimloc.import_ifc"
    bl_label = "Import IFC (BIMLoc)"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".ifc"
    filter_glob: StringProperty(default="*.ifc", options={"HIDDEN"})
    skip_classes: StringProperty(name="Skip classes", default=",".join(DEFAULT_EXCLUDE),
                                 description="IFC classes not to import, comma-separated (subclasses too)")
    storeys: StringProperty(name="Storeys", default="",
                            description="Import only these storeys (names or GlobalIds, comma-separated)")
    merge_per_storey: BoolProperty(name="Merge per storey", default=False,
                                   description="One object per storey (for very large models)")
    modal: BoolProperty(name="Modal", default=True, options={"HIDDEN", "SKIP_SAVE"})

    def _session(self, context):
        wm = context.window_manager

        def progress(done, total, message):
            context.workspace.status_text_set(f"BIMLoc: {message} {done}/{total}") \
                if context.workspace is not None else None
            wm.progress_update(int(100 * done / total) if total else 0)

        return ImportSession(context.scene, self.filepath, _split(self.skip_classes), _split(self.storeys),
                             self.merge_per_storey, progress=progress)

    def _finish(self, context, session) -> set:
        rep = session.report
        failed = len(rep["failures"])
        msg = (f"{Path(rep['file']).name}: {rep['products_with_body']} products with a body, "
               f"{rep['objects_created']} objects created, {rep['objects_updated']} updated, "
               f"{failed} failed to triangulate" + (f" (first: {rep['failures'][0]['guid']} "
                                                    f"{rep['failures'][0]['reason']})" if failed else ""))
        for note in rep["notes"]:
            self.report({"INFO"}, note)
        self.report({"WARNING"} if failed else {"INFO"}, msg)
        set_step_state(context.scene, "model", "done",
                       {"objects": rep["objects_created"] + rep["objects_updated"], "failed": failed,
                        "without body": rep["without_body"]["count"]}, msg)
        return {"FINISHED"}

    def _fail(self, context, exc) -> set:
        self.report({"ERROR"}, str(exc))
        set_step_state(context.scene, "model", "failed", message=str(exc))
        return {"CANCELLED"}

    def _end_ui(self, context):
        context.window_manager.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def execute(self, context):
        session = self._session(context)
        context.window_manager.progress_begin(0, 100)
        try:
            session.run()
        except BimlocError as exc:
            return self._fail(context, exc)
        finally:
            self._end_ui(context)
        return self._finish(context, session)

    def invoke(self, context, event):
        if not self.filepath:
            return ImportHelper.invoke(self, context, event)
        if not self.modal or context.window is None:
            return self.execute(context)
        self._s = self._session(context)
        context.window_manager.progress_begin(0, 100)
        self._timer = context.window_manager.event_timer_add(0.01, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._s.cancel()
            return self._stop(context, self._fail(context, Cancelled(f"{self._s.path}: import cancelled")))
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            more = self._s.step()
        except BimlocError as exc:
            return self._stop(context, self._fail(context, exc))
        return {"RUNNING_MODAL"} if more else self._stop(context, self._finish(context, self._s))

    def _stop(self, context, result):
        context.window_manager.event_timer_remove(self._timer)
        self._end_ui(context)
        return result


def import_to_blend(ifc_path, blend_path, skip_classes=DEFAULT_EXCLUDE, storeys=(), merge_per_storey=False,
                    progress: ProgressFn = no_progress) -> dict:
    """Batch import into a new scene, written to ``blend_path`` (atomically); returns the report."""
    from ..bimloc_addon.fileio import atomic_path

    scene = bpy.data.scenes.new(Path(ifc_path).stem)
    try:
        session = ImportSession(scene, ifc_path, skip_classes, storeys, merge_per_storey, progress=progress)
        report = session.run()
        with atomic_path(blend_path, suffix=".blend") as tmp:
            bpy.data.libraries.write(str(tmp), {scene}, fake_user=True, compress=True)
    except BaseException:
        bpy.data.scenes.remove(scene)
        raise
    report["blend"] = str(blend_path)
    return report


def menu_import(self, context):
    self.layout.operator(BIMLOC_OT_import_ifc.bl_idname, text="IFC, by storey (BIMLoc) (.ifc)")


classes = (BIMLOC_OT_import_ifc,)
menus = [("TOPBAR_MT_file_import", menu_import)]
