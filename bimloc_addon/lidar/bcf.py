"""BCF 2.1 topics for as-built deviations: one topic per deviating element (and per not-in-BIM cluster
when asked), each with a markup, a perspective viewpoint that selects the element and a snapshot
raycast from the BIM (engine raycaster) with the deviating scan points drawn in.

Layout of the .bcfzip: ``bcf.version`` and one folder per topic (named by its GUID) holding
``markup.bcf``, ``viewpoint.bcfv`` and ``snapshot.png``. Camera coordinates are the BIM frame, metres.
"""

from __future__ import annotations

import datetime as _dt
import uuid
import zipfile
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from ..camera import Intrinsics
from ..errors import InputError
from ..fileio import atomic_path
from ..transforms import look_at

FIELD_OF_VIEW_DEG = 60.0
SNAPSHOT_SIZE = (640, 480)
VERSION_XML = ('<?xml version="1.0" encoding="UTF-8"?>\n'
               '<Version VersionId="2.1" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" '
               'xsi:noNamespaceSchemaLocation="version.xsd">\n  <DetailedVersion>2.1</DetailedVersion>\n'
               '</Version>\n')


def _guid(*parts) -> str:
    """A stable UUID from the topic's content, so the same deviations give the same files."""
    return str(uuid.uuid5(uuid.NAMESPACE_URL, "bimloc:" + "/".join(map(str, parts))))


def viewpoint_for(target: np.ndarray, trajectory=None, distance_m: float = 3.0) -> np.ndarray:
    """Camera-to-world pose (OpenCV axes) looking at ``target`` from the side the sensor saw it from:
    along the direction to the nearest trajectory position, ``distance_m`` away, 0.5 m above it."""
    target = np.asarray(target, dtype=np.float64)
    direction = np.array([1.0, 0.0, 0.0])
    if trajectory is not None and len(trajectory):
        pos = trajectory.positions
        near = pos[np.argmin(np.linalg.norm(pos[:, :2] - target[:2], axis=1))]
        d = near[:2] - target[:2]
        if np.linalg.norm(d) > 1e-6:
            direction = np.array([d[0], d[1], 0.0]) / np.linalg.norm(d)
    eye = target + distance_m * direction + np.array([0.0, 0.0, 0.5])
    return look_at(eye, target)


def snapshot(mesh, T_wc: np.ndarray, highlight_element: int | None, points: np.ndarray | None) -> bytes:
    """PNG bytes: the BIM raycast at ``T_wc`` (Lambert grey), the planned element tinted blue and the
    deviating scan points in red."""
    import cv2

    from ..render.raycast import MeshScene

    scene = mesh if isinstance(mesh, MeshScene) else MeshScene(*mesh)
    w, h = SNAPSHOT_SIZE
    intr = Intrinsics.from_fov(w, h, hfov_deg=FIELD_OF_VIEW_DEG)
    view = scene.render(intr, T_wc)
    light = np.array([0.35, 0.55, 0.76])
    shade = 0.35 + 0.65 * np.abs(view.normal @ (light / np.linalg.norm(light)))
    img = np.repeat((np.clip(shade, 0, 1) * 220)[..., None], 3, axis=2)
    img[~view.hit] = 30
    if highlight_element is not None:
        mask = view.element == highlight_element
        img[mask] = 0.5 * img[mask] + 0.5 * np.array([230.0, 120.0, 40.0])  # BGR: blue
    img = img.astype(np.uint8)
    if points is not None and len(points):
        px, depth = intr.project_world(T_wc, points)
        ok = (depth > 0) & np.all(np.isfinite(px), axis=1)
        for u, v in np.round(px[ok]).astype(int):
            if 0 <= u < w and 0 <= v < h:
                cv2.circle(img, (int(u), int(v)), 2, (40, 40, 230), -1)
    ok, png = cv2.imencode(".png", img)
    return png.tobytes()


def _vec(tag: str, v) -> str:
    return f"<{tag}><X>{v[0]:.6f}</X><Y>{v[1]:.6f}</Y><Z>{v[2]:.6f}</Z></{tag}>"


def viewpoint_xml(guid: str, T_wc: np.ndarray, ifc_guids: list[str]) -> str:
    """A VisualizationInfo with a perspective camera (BCF: direction = view axis, up = image up)."""
    direction = T_wc[:3, 2]
    up = -T_wc[:3, 1]  # OpenCV y points down in the image
    comps = "".join(f'<Component IfcGuid="{escape(g)}"/>' for g in ifc_guids if g)
    selection = f"<Selection>{comps}</Selection>" if comps else ""
    coloring = f'<Coloring><Color Color="FFE03C28">{comps}</Color></Coloring>' if comps else ""
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            f'<VisualizationInfo Guid="{guid}">\n'
            f'  <Components>{selection}<Visibility DefaultVisibility="true"/>{coloring}</Components>\n'
            f'  <PerspectiveCamera>{_vec("CameraViewPoint", T_wc[:3, 3])}'
            f'{_vec("CameraDirection", direction)}{_vec("CameraUpVector", up)}'
            f'<FieldOfView>{FIELD_OF_VIEW_DEG:.1f}</FieldOfView></PerspectiveCamera>\n'
            '</VisualizationInfo>\n')


def markup_xml(topic_guid: str, viewpoint_guid: str, title: str, description: str, labels: list[str],
               model_file: str | None, date: str) -> str:
    header = (f'  <Header><File isExternal="true"><Filename>{escape(model_file)}</Filename>'
              f'<Date>{date}</Date></File></Header>\n') if model_file else ""
    label_xml = "".join(f"<Labels>{escape(lbl)}</Labels>" for lbl in labels)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<Markup>\n' + header +
            f'  <Topic Guid="{topic_guid}" TopicType="Issue" TopicStatus="Open">\n'
            f'    <Title>{escape(title)}</Title>{label_xml}\n'
            f'    <CreationDate>{date}</CreationDate><CreationAuthor>BIMLoc</CreationAuthor>\n'
            f'    <Description>{escape(description)}</Description>\n'
            '  </Topic>\n'
            f'  <Viewpoints Guid="{viewpoint_guid}"><Viewpoint>viewpoint.bcfv</Viewpoint>'
            '<Snapshot>snapshot.png</Snapshot></Viewpoints>\n</Markup>\n')


def topics(deviations: dict, include_clutter: bool = False) -> list[dict]:
    """One topic description per deviating element (then per not-in-BIM cluster if asked)."""
    out = []
    for k, e in enumerate(deviations.get("elements", [])):
        off = e["offset"]
        out.append({"key": ("element", e.get("guid") or e["element"]), "label": k, "element": e["element"],
                    "guids": [e.get("guid") or ""], "target": np.asarray(e["centroid"]),
                    "title": f"As-built deviation: {e.get('ifc_class') or 'element'} "
                             f"{e.get('name') or e.get('guid')} is {e['offset_m']:.2f} m off",
                    "labels": ["as-built deviation", "LiDAR"],
                    "description": (f"LiDAR scans place {e.get('ifc_class') or 'the element'} "
                                    f"{e.get('guid')} ({e.get('name') or 'unnamed'}) "
                                    f"{e['offset_m']:.3f} m from "
                                    f"its planned position (offset x {off[0]:+.3f}, y {off[1]:+.3f}, "
                                    f"z {off[2]:+.3f} m); seen in {e['n_scans']} scans, {e['n_points']} "
                                    f"surface samples, mean distance to the planned surface "
                                    f"{e['mean_distance_m']:.3f} m.")})
    if include_clutter:
        n_el = len(out)
        for k, c in enumerate(deviations.get("not_in_bim", [])):
            ext = c["extent_m"]
            out.append({"key": ("clutter", *np.round(c["centroid"], 2)), "label": n_el + k, "element": None,
                        "guids": [], "target": np.asarray(c["centroid"]),
                        "title": f"Not in the BIM: object of {ext[0]:.1f} x {ext[1]:.1f} x {ext[2]:.1f} m",
                        "labels": ["not in BIM", "LiDAR"],
                        "description": f"Scan points {c['mean_distance_m']:.2f} m on average from any BIM "
                                       f"surface, seen in {c['n_scans']} scans."})
    return out


def write_bcf(path, deviations: dict | None, bim_map, trajectory=None, include_clutter: bool = False,
              model_file: str | None = None) -> list[str]:
    """Write the .bcfzip; returns the topic GUIDs. The snapshot needs the map's mesh (MAP.mesh.ply)."""
    if deviations is None:
        raise InputError("no deviations to export (localize first)")
    if bim_map.mesh is None:
        raise InputError(f"{bim_map.source}: BCF snapshots need the BIM triangles: put MAP.mesh.ply beside "
                         "the map or localize with --model MODEL.ifc")
    from ..render.raycast import MeshScene

    scene = MeshScene(*bim_map.mesh)
    date = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    points, labels = deviations.get("points"), deviations.get("labels")
    guids = []
    with atomic_path(path, suffix=".bcfzip") as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("bcf.version", VERSION_XML)
        for topic in topics(deviations, include_clutter):
            tg, vg = _guid("topic", *topic["key"]), _guid("viewpoint", *topic["key"])
            T = viewpoint_for(topic["target"], trajectory)
            pts = points[labels == topic["label"]] if points is not None and labels is not None else None
            z.writestr(f"{tg}/markup.bcf", markup_xml(tg, vg, topic["title"], topic["description"],
                                                      topic["labels"], model_file, date))
            z.writestr(f"{tg}/viewpoint.bcfv", viewpoint_xml(vg, T, topic["guids"]))
            z.writestr(f"{tg}/snapshot.png", snapshot(scene, T, topic["element"], pts))
            guids.append(tg)
    return guids


def read_bcf_topics(path) -> list[dict]:
    """Title, GUID and selected IfcGuids of each topic in a .bcfzip (for checks and the round trip)."""
    import xml.etree.ElementTree as ET

    path = Path(path)
    out = []
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        for name in sorted(n for n in names if n.endswith("/markup.bcf")):
            folder = name.rsplit("/", 1)[0]
            markup = ET.fromstring(z.read(name))
            topic = markup.find("Topic")
            vp = ET.fromstring(z.read(f"{folder}/viewpoint.bcfv"))
            cam = vp.find("PerspectiveCamera")
            out.append({"guid": topic.get("Guid"), "title": topic.findtext("Title"),
                        "selected": [c.get("IfcGuid") for c in vp.findall("Components/Selection/Component")],
                        "camera": {t: [float(cam.find(t).findtext(a)) for a in "XYZ"]
                                   for t in ("CameraViewPoint", "CameraDirection", "CameraUpVector")},
                        "has_snapshot": f"{folder}/snapshot.png" in names})
    return out
