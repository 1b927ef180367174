"""File › Import › IFC (BIMLoc): one object per IFC product, in collections by project › site › building ›
storey, meshes shared by representation, materials shared by surface style.

The work is an ``ImportSession`` whose ``step()`` does a slice of it (triangulate a batch of products,
build a batch of datablocks) and returns False when done: ``execute`` loops over it, the modal operator
calls it on timer events (Esc cancels), and tests call it directly (the bpy module has no event loop).
Nothing touches the scene until the last step links what was built; a failure or a cancel removes
what was built. Re-importing a file updates objects in place, matched by ``ifc_guid``.
"""

from __future__ import annotations

import importlib
import json
import sys
import time
from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..bimloc_addon.bim.model import DEFAULT_EXCLUDE, ModelLoader, require_ifcopenshell
from ..bimloc_addon.bim.report import import_report
from ..bimloc_addon.errors import BimlocError, Cancelled
from ..bimloc_addon.progress import ProgressFn, no_progress
from ..panels.state import set_step_state
from . import convert

FAR_M = 1000.0  # coordinates beyond this get a false origin (float32 keeps ~0.06 mm at 1 km)
BUILD_BATCH = 500  # objects built per step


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
    """One IFC import into ``scene``, done in steps."""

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
        self._new: list = []  # (collection of bpy.data, datablock) created by this session
        self._todo: list = []  # element meshes (or storey groups) still to build
        self._built: list = []  # results of _build()
        self._t0 = time.perf_counter()
        self.timings_s: dict[str, float] = {}

    # --- stepping -----------------------------------------------------------------------------------
    def step(self) -> bool:
        """Do the next slice of work; False when finished. Raises BimlocError (after cleaning up)."""
        try:
            return getattr(self, f"_step_{self._stage}")()
        except BaseException:
            self.cancel()
            raise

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
        for coll, block in reversed(self._new):
            try:
                coll.remove(block)
            except ReferenceError:  # already removed with its owner
                pass
        self._new.clear()
        self._stage = "cancelled"

    def _track(self, coll, block):
        self._new.append((coll, block))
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
        if self.loader.step(budget_s=0.1):
            self.progress(self.loader.done, self.loader.total, "triangulating")
            return True
        self.model = self.loader.finish()
        self.timings_s["triangulate"] = time.perf_counter() - self._t0
        self._prepare()
        self._stage = "build"
        return True

    def _step_build(self) -> bool:
        batch, self._todo = self._todo[:BUILD_BATCH], self._todo[BUILD_BATCH:]
        for item in batch:
            self._built.append(self._build(item))
        self.progress(len(self._built), len(self._built) + len(self._todo), "building objects")
        if not self._todo:
            self._stage = "link"
        return True

    def _step_link(self) -> bool:
        self._link()
        self._stage = "done"
        self.timings_s["total"] = time.perf_counter() - self._t0
        return False

    # --- building -----------------------------------------------------------------------------------
    def _prepare(self) -> None:
        """False origin, materials, and the list of objects to build (per product or per storey)."""
        model = self.model
        scene_origin = self.scene.get("bimloc_false_origin")
        if scene_origin is not None:
            self.origin = np.asarray(scene_origin, dtype=np.float64)
        else:
            lo, hi = model.world_bounds()
            far = np.maximum(np.abs(lo), np.abs(hi)) > FAR_M
            self.origin = np.where(far, np.round((lo + hi) / 2.0), 0.0)
        self.materials = [self._material(m) for m in model.materials]
        self._existing = {o.get("ifc_guid"): o for o in bpy.data.objects if o.get("ifc_guid")}
        self._meshes: dict[str, tuple] = {}
        if self.merge_per_storey:
            groups: dict[str | None, list] = {}
            for em in model.meshes:
                groups.setdefault(self._storey_or_container(em.element.container), []).append(em)
            self._todo = list(groups.items())
        else:
            # Blender keeps IDs sorted by name and inserts from the end: creating objects in name order
            # keeps each insertion O(1) (in file order, 20,000 objects took ~15 s instead of ~2 s).
            self._todo = sorted(model.meshes, key=_object_name)

    def _build(self, item) -> tuple:
        """(guid, object, mesh, Blender matrix (float64, false origin removed), container guid); the
        object is new and unlinked, or None when an existing object with this GlobalId will be updated."""
        if self.merge_per_storey:
            guid, mesh, props, container = self._merged_mesh(*item)
            T = np.eye(4)
            name = props["ifc_name"] + " (merged)"
        else:
            em = item
            if em.geometry_id not in self._meshes:
                self._meshes[em.geometry_id] = self._mesh(em)
            mesh, local_offset = self._meshes[em.geometry_id]
            T = em.matrix.copy()
            T[:3, 3] += T[:3, :3] @ local_offset
            T[:3, 3] -= self.origin
            el = em.element
            guid, container, name = el.guid, el.container, _object_name(em)
            props = {"ifc_guid": el.guid, "ifc_class": el.ifc_class, "ifc_name": el.name,
                     "ifc_storey": el.storey or "", "ifc_file": str(self.path)}
        obj = None
        if guid not in self._existing:
            obj = self._track(bpy.data.objects, bpy.data.objects.new(name, mesh))
            obj.matrix_world = convert.blender_matrix_from_pose(T, camera=False)
            for k, v in props.items():
                obj[k] = v
        return guid, obj, mesh, T, props, container

    def _material(self, m: dict):
        key = f"{m['name']}|{','.join(f'{c:.4f}' for c in m['rgba'])}"
        for mat in bpy.data.materials:
            if mat.get("ifc_style") == key:
                return mat
        mat = self._track(bpy.data.materials, convert.new_material(m["name"], m["rgba"]))
        mat["ifc_style"] = key
        return mat

    def _mesh(self, em):
        """One mesh per geometry; far-off local coordinates are re-centred (returned as the offset)."""
        v, faces, mat_ids = em.vertices, em.faces, em.material_ids
        offset = np.zeros(3)
        if len(v) and np.abs(v).max() > FAR_M:
            offset = np.round((v.min(0) + v.max(0)) / 2.0)
        keep = _proper_triangles(faces)
        slots, slot_of = self._slots(mat_ids)
        face_data = {"material_index": slot_of[mat_ids[keep]]} if slots else None
        name = _object_name(em)  # named after its first user: created in name order too (see _prepare)
        mesh = self._track(bpy.data.meshes, convert.mesh_from_arrays(name, v, faces[keep], offset=offset,
                                                                     face_data=face_data))
        mesh["ifc_representation"] = em.representation_id
        for s in slots:
            mesh.materials.append(self.materials[s])
        return mesh, offset

    def _merged_mesh(self, key, ems) -> tuple:
        """One mesh for a storey (or a container above storeys) in world coordinates minus the false
        origin, with an INT face attribute ``ifc_element`` indexing the object's ``ifc_guids`` list."""
        verts, faces, mats, owner, n = [], [], [], [], 0
        for i, em in enumerate(ems):
            verts.append(em.world_vertices() - self.origin)
            faces.append(em.faces + n)
            mats.append(em.material_ids)
            owner.append(np.full(len(em.faces), i, dtype=np.int32))
            n += len(em.vertices)
        faces, mats, owner = np.vstack(faces), np.concatenate(mats), np.concatenate(owner)
        keep = _proper_triangles(faces)
        slots, slot_of = self._slots(mats)
        node = self.model.spatial.get(key) if key else None
        label = node.name if node else "unplaced"
        mesh = self._track(bpy.data.meshes, convert.mesh_from_arrays(
            f"{label} (merged)", np.vstack(verts), faces[keep],
            face_data={"material_index": slot_of[mats[keep]], "ifc_element": owner[keep]}))
        for s in slots:
            mesh.materials.append(self.materials[s])
        guid = (node.guid if node else "unplaced") + ":merged"
        props = {"ifc_guid": guid, "ifc_class": node.ifc_class if node else "", "ifc_name": label,
                 "ifc_storey": label if node and node.ifc_class == "IfcBuildingStorey" else "",
                 "ifc_file": str(self.path), "ifc_guids": [em.element.guid for em in ems],
                 "ifc_classes": [em.element.ifc_class for em in ems]}
        return guid, mesh, props, key

    def _slots(self, mat_ids):
        """Material slots used by per-face material ids: (sorted model material indices, slot per id)."""
        slots = sorted({int(i) for i in np.unique(mat_ids) if i >= 0})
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
    def _collections(self) -> dict[str, object]:
        """A collection per spatial node (reused when an earlier import made it), parents first."""
        existing = {c.get("ifc_guid"): c for c in bpy.data.collections if c.get("ifc_guid")}
        out = {}

        def get(guid):
            if guid in out:
                return out[guid]
            node = self.model.spatial[guid]
            coll = existing.get(guid)
            if coll is None:
                coll = self._track(bpy.data.collections,
                                   bpy.data.collections.new(f"{node.ifc_class}/{node.name}"))
                coll["ifc_guid"], coll["ifc_class"], coll["ifc_name"] = node.guid, node.ifc_class, node.name
            parent = get(node.parent) if node.parent else self.scene.collection
            if coll.name not in parent.children:
                parent.children.link(coll)
            out[guid] = coll
            return coll

        for guid in self.model.spatial:
            get(guid)
        return out

    def _link(self) -> None:
        """The only step that changes the scene: collections, new objects, existing ones updated."""
        collections = self._collections()
        root = collections.get(next(iter(self.model.spatial), None)) or self.scene.collection
        convert.set_false_origin(self.scene, self.origin)
        self.scene["bimloc_georef"] = json.dumps(self.model.georef)
        old_meshes, created, updated = set(), 0, 0
        for guid, obj, mesh, T, props, container in self._built:
            if obj is None:
                obj = self._existing[guid]
                if obj.data is not mesh:
                    old_meshes.add(obj.data)
                    obj.data = mesh
                obj.matrix_world = convert.blender_matrix_from_pose(T, camera=False)
                for k, v in props.items():
                    obj[k] = v
                for coll in list(obj.users_collection):
                    coll.objects.unlink(obj)
                updated += 1
            else:
                created += 1
            collections.get(container, root).objects.link(obj)
        for me in old_meshes:
            if me is not None and me.users == 0:
                bpy.data.meshes.remove(me)
        built = {b[0] for b in self._built}
        stale = sorted(g for g, o in self._existing.items()
                       if o.get("ifc_file") == str(self.path) and g not in built)
        self.report = import_report(self.model, objects_created=created, objects_updated=updated,
                                    meshes=len(self._built) if self.merge_per_storey else len(self._meshes),
                                    false_origin=self.origin, stale_objects=stale, notes=self.notes,
                                    timings_s=self.timings_s)
        self._new.clear()


def _object_name(em) -> str:
    return f"{em.element.ifc_class}/{em.element.name or em.element.guid}"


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
