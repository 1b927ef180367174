"""Object detections per frame: YOLO txt, COCO JSON and MOTChallenge CSV readers and writers.

Boxes are kept as ``x0, y0, x1, y1`` in pixel-EDGE coordinates, as COCO and YOLO define them: (0, 0) is
the image's top-left corner and the image spans [0, width] x [0, height]. OpenCV intrinsics put pixel
(0, 0)'s CENTRE at (0, 0), so a box point goes to OpenCV pixels by subtracting 0.5
(:func:`edge_to_pixel_centre`). MOTChallenge counts pixels from 1 (its top-left pixel is (1, 1)), so its
``bb_left`` is our ``x0 + 1``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import read_json, write_json, write_text
from .values import number, parse_number, parse_whole, read_text, whole

MAX_PIXEL = 1e6  # a box coordinate beyond this is not in any image

# The 80 COCO class names in YOLO's order (index = YOLO class id); the default names of YOLO models.
COCO80 = (
    "person bicycle car motorcycle airplane bus train truck boat traffic_light fire_hydrant stop_sign "
    "parking_meter bench bird cat dog horse sheep cow elephant bear zebra giraffe backpack umbrella handbag "
    "tie suitcase frisbee skis snowboard sports_ball kite baseball_bat baseball_glove skateboard surfboard "
    "tennis_racket bottle wine_glass cup fork knife spoon bowl banana apple sandwich orange broccoli carrot "
    "hot_dog pizza donut cake chair couch potted_plant bed dining_table toilet tv laptop mouse remote "
    "keyboard cell_phone microwave oven toaster sink refrigerator book clock vase scissors teddy_bear "
    "hair_drier toothbrush"
).split(" ")
COCO80 = tuple(n.replace("_", " ") for n in COCO80)
# COCO's own category ids of those 80 classes (1..90 with gaps), as COCO JSON results use them.
COCO_CATEGORY_IDS = (
    *range(1, 12),
    *range(13, 26),
    27,
    28,
    *range(31, 45),
    *range(46, 66),
    67,
    70,
    *range(72, 83),
    *range(84, 91),
)
_COCO_NAME_BY_ID = dict(zip(COCO_CATEGORY_IDS, COCO80, strict=True))


@dataclass
class FrameDetections:
    """The detections of one frame. ``boxes`` (N, 4) x0, y0, x1, y1 in pixel-edge coordinates."""

    frame: int
    boxes: np.ndarray
    classes: list[str]
    scores: np.ndarray
    track_ids: np.ndarray  # (N,) int, -1 where the source gives none
    timestamp: float | None = None
    image: str | None = None  # file name the detections belong to, when the source names one
    source: str = ""

    def __post_init__(self):
        self.boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 4)
        n = len(self.boxes)
        self.scores = np.ones(n) if self.scores is None else np.asarray(self.scores, dtype=np.float64)
        self.track_ids = (
            np.full(n, -1, dtype=np.int64)
            if self.track_ids is None
            else np.asarray(self.track_ids, dtype=np.int64)
        )
        self.classes = list(self.classes)

    def __len__(self) -> int:
        return len(self.boxes)


@dataclass
class DetectionSet:
    """Detections of a whole sequence, one entry per frame (sorted by frame)."""

    frames: list[FrameDetections] = field(default_factory=list)
    width: int | None = None
    height: int | None = None
    first_frame: int = 0  # the number of a video's first frame in this file's numbering (MOT: 1)

    def by_frame(self) -> dict[int, FrameDetections]:
        return {f.frame: f for f in self.frames}

    @property
    def n_boxes(self) -> int:
        return sum(len(f) for f in self.frames)


def edge_to_pixel_centre(points) -> np.ndarray:
    """Pixel-edge coordinates (COCO/YOLO) to OpenCV pixel-centre coordinates: subtract 0.5 px."""
    return np.asarray(points, dtype=np.float64) - 0.5


def _group(rows, source: str) -> list[FrameDetections]:
    """rows: (frame, box, class, score, track, timestamp, image) -> FrameDetections per frame."""
    by: dict[int, list] = {}
    for r in rows:
        by.setdefault(r[0], []).append(r)
    out = []
    for frame in sorted(by):
        rs = by[frame]
        out.append(
            FrameDetections(
                frame,
                np.array([r[1] for r in rs], dtype=np.float64).reshape(-1, 4),
                [r[2] for r in rs],
                np.array([r[3] for r in rs]),
                np.array([r[4] for r in rs], dtype=np.int64),
                rs[0][5],
                rs[0][6],
                source,
            )
        )
    return out


# --- COCO JSON --------------------------------------------------------------------------------------
def read_coco(path) -> DetectionSet:
    """COCO JSON: a dataset (``images``, ``annotations``, ``categories``) or a results list of
    ``{"image_id", "category_id", "bbox": [x, y, w, h], "score"}`` (class names then from COCO's category
    ids, 1 = person … 90 = toothbrush).

    The frame of an image is its ``frame_index`` / ``frame_id`` / ``frame`` key, else its ``id``;
    ``timestamp`` is read when present; ``track_id`` / ``instance_id`` on annotations give identities.
    """
    path = Path(path)
    data = _read_json(path)
    if isinstance(data, list):
        data = {"annotations": data}
    if not isinstance(data, dict) or "annotations" not in data:
        raise InputError(f"{path}: expected a COCO object with 'annotations' (or a list of results)")
    names = {}
    for i, c in enumerate(_list(data, "categories", path)):
        if not isinstance(c, dict) or "id" not in c or "name" not in c:
            raise InputError(f"{path}: categories[{i}] needs an integer 'id' and a 'name'")
        names[whole(c["id"], f"{path}: categories[{i}]", "id")] = str(c["name"])
    images, width, height = {}, None, None
    for i, im in enumerate(_list(data, "images", path)):
        where = f"{path}: images[{i}]"
        if not isinstance(im, dict) or "id" not in im:
            raise InputError(f"{where} needs an integer 'id'")
        iid = whole(im["id"], where, "id")
        key = next((k for k in ("frame_index", "frame_id", "frame") if k in im), None)
        frame = iid if key is None else whole(im[key], where, key)
        ts = None if im.get("timestamp") is None else number(im["timestamp"], where, "timestamp")
        images[iid] = (frame, ts, None if im.get("file_name") is None else str(im["file_name"]))
        if "width" in im:
            width = whole(im["width"], where, "width", 1, 1 << 16)
        if "height" in im:
            height = whole(im["height"], where, "height", 1, 1 << 16)
    rows = []
    for i, a in enumerate(_list(data, "annotations", path)):
        where = f"{path}: annotations[{i}]"
        if not isinstance(a, dict) or "bbox" not in a or "image_id" not in a:
            raise InputError(f"{where} needs 'image_id' and 'bbox': [x, y, width, height]")
        bbox = a["bbox"]
        if not isinstance(bbox, list) or len(bbox) != 4:
            raise InputError(f"{where} needs 'image_id' and 'bbox': [x, y, width, height], "
                             f"got bbox {bbox!r:.60}")
        x, y, w, h = (number(v, where, f"bbox[{k}]") for k, v in enumerate(bbox))
        iid = whole(a["image_id"], where, "image_id")
        cid = whole(a.get("category_id", 0), where, "category_id")
        if w < 0 or h < 0:
            raise InputError(f"{where}: bbox width and height must be >= 0, got {w}, {h}")
        if max(abs(x), abs(y), w, h) > MAX_PIXEL:
            raise InputError(f"{where}: bbox {bbox} is far outside any image (|value| > {MAX_PIXEL:g} px)")
        if images and iid not in images:
            raise InputError(f"{where}: image_id {iid} is not in 'images'")
        frame, ts, fname = images.get(iid, (iid, None, None))
        cls = names.get(cid) or (_COCO_NAME_BY_ID.get(cid, str(cid)) if not names else str(cid))
        track_key = "track_id" if "track_id" in a else "instance_id"
        track = whole(a.get(track_key, -1), where, track_key)
        score = number(a.get("score", 1.0), where, "score")
        rows.append((frame, (x, y, x + w, y + h), cls, score, track, ts, fname))
    # The lowest-numbered image is the footage's first frame (a COCO file lists every image, boxes or not).
    first = min((f for f, _, _ in images.values()), default=0)
    return DetectionSet(_group(rows, str(path)), width, height, first_frame=first)


def write_coco(path, dets: DetectionSet) -> None:
    """COCO dataset JSON; one image per frame (``frame_index``, ``timestamp`` kept)."""
    classes = sorted({c for f in dets.frames for c in f.classes})
    cat = {c: i + 1 for i, c in enumerate(classes)}
    images, anns = [], []
    for k, f in enumerate(dets.frames):
        im = {"id": k + 1, "frame_index": f.frame, "file_name": f.image or f"{f.frame:06d}.png"}
        if dets.width:
            im.update(width=dets.width, height=dets.height)
        if f.timestamp is not None:
            im["timestamp"] = f.timestamp
        images.append(im)
        for b, c, s, t in zip(f.boxes, f.classes, f.scores, f.track_ids, strict=True):
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": k + 1,
                    "category_id": cat[c],
                    "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]],
                    "score": float(s),
                    "track_id": int(t),
                    "area": float((b[2] - b[0]) * (b[3] - b[1])),
                    "iscrowd": 0,
                }
            )
    write_json(
        path,
        {"images": images, "annotations": anns, "categories": [{"id": i, "name": c} for c, i in cat.items()]},
    )


# --- YOLO txt ---------------------------------------------------------------------------------------
def read_yolo(path, width: int, height: int, names=None) -> DetectionSet:
    """YOLO txt: one file per image (or a folder of them), lines ``class cx cy w h [conf]``, normalized to
    the image size. Class ids map to ``names``, else to a ``classes.txt`` beside the files, else COCO-80.
    The frame is the last number in the file name (``frame_000042.txt`` -> 42), else the file's order."""
    path = Path(path)
    files = sorted(p for p in path.glob("*.txt") if p.name != "classes.txt") if path.is_dir() else [path]
    if not files or not files[0].is_file():
        raise InputError(f"{path}: no YOLO .txt files found")
    if names is None:
        names_file = files[0].parent / "classes.txt"
        names = read_text(names_file, "class names file").split("\n") if names_file.is_file() else COCO80
        names = [n.strip() for n in names if n.strip()]
    rows = []
    for order, fp in enumerate(files):
        nums = re.findall(r"\d+", fp.stem)
        frame = int(nums[-1]) if nums else order
        for lineno, line in enumerate(read_text(fp, "YOLO file").splitlines(), 1):
            parts = line.split()
            if not parts or parts[0].startswith("#"):
                continue
            try:
                if len(parts) not in (5, 6):
                    raise ValueError
                cid = int(parts[0])
                cx, cy, w, h = (float(v) for v in parts[1:5])
                conf = float(parts[5]) if len(parts) == 6 else 1.0
            except ValueError:
                raise InputError(
                    f"{fp}:{lineno}: expected 'class cx cy w h [conf]' (normalized), got {line.strip()!r}"
                ) from None
            if not all(math.isfinite(v) for v in (cx, cy, w, h, conf)):
                raise InputError(f"{fp}:{lineno}: NaN or infinite value in {line.strip()[:80]!r}")
            if not (0 <= cid < len(names)):
                raise InputError(f"{fp}:{lineno}: class id {cid} has no name ({len(names)} names)")
            if min(cx, cy, w, h) < -0.5 or max(cx, cy, w, h) > 1.5:
                raise InputError(f"{fp}:{lineno}: coordinates must be normalized to the image (0..1)")
            box = ((cx - w / 2) * width, (cy - h / 2) * height, (cx + w / 2) * width, (cy + h / 2) * height)
            rows.append((frame, box, names[cid], conf, -1, None, fp.stem))
    return DetectionSet(_group(rows, str(path)), width, height)


def write_yolo(folder, dets: DetectionSet, names: list[str]) -> None:
    """One ``frame_NNNNNN.txt`` per frame plus ``classes.txt``."""
    folder = Path(folder)
    w, h = dets.width, dets.height
    if not w or not h:
        raise InputError("write_yolo needs the image width and height")
    index = {n: i for i, n in enumerate(names)}
    for f in dets.frames:
        lines = []
        for b, c, s in zip(f.boxes, f.classes, f.scores, strict=True):
            cx, cy, bw, bh = (
                (b[0] + b[2]) / 2 / w,
                (b[1] + b[3]) / 2 / h,
                (b[2] - b[0]) / w,
                (b[3] - b[1]) / h,
            )
            lines.append(f"{index[c]} {cx:.8f} {cy:.8f} {bw:.8f} {bh:.8f} {s:.6f}")
        write_text(folder / f"frame_{f.frame:06d}.txt", "\n".join(lines) + "\n")
    write_text(folder / "classes.txt", "\n".join(names) + "\n")


# --- MOTChallenge CSV -------------------------------------------------------------------------------
_MOT_BOX = ("bb_left", "bb_top", "bb_width", "bb_height")


def read_mot(path, class_name: str = "person") -> DetectionSet:
    """MOTChallenge ``frame, id, bb_left, bb_top, bb_width, bb_height, conf[, x, y, z]``; pixels counted
    from 1 (bb_left = x0 + 1). Every box gets ``class_name`` (MOT sequences are pedestrians)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: MOT file does not exist")
    rows = []
    for lineno, line in enumerate(read_text(path, "MOT file").splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [p.strip() for p in s.split(",")]
        where = f"{path}:{lineno}"
        if len(parts) < 6:
            raise InputError(
                f"{where}: expected 'frame, id, bb_left, bb_top, bb_width, bb_height, conf, …', "
                f"got {s[:80]!r}"
            )
        frame, tid = parse_whole(parts[0], where, "frame"), parse_whole(parts[1], where, "id")
        left, top, w, h = (parse_number(v, where, n) for v, n in zip(parts[2:6], _MOT_BOX, strict=True))
        conf = parse_number(parts[6], where, "conf") if len(parts) > 6 else 1.0
        if w < 0 or h < 0 or max(abs(left), abs(top), w, h) > MAX_PIXEL:
            raise InputError(f"{where}: box {left}, {top}, {w}, {h}: width and height must be >= 0 and the "
                             "box "
                             f"within {MAX_PIXEL:g} px")
        x0, y0 = left - 1.0, top - 1.0
        rows.append((frame, (x0, y0, x0 + w, y0 + h), class_name, conf, tid, None, None))
    return DetectionSet(_group(rows, str(path)), first_frame=1)


def write_mot(path, dets: DetectionSet) -> None:
    lines = []
    for f in dets.frames:
        for b, s, t in zip(f.boxes, f.scores, f.track_ids, strict=True):
            lines.append(
                f"{f.frame},{int(t)},{b[0] + 1:.3f},{b[1] + 1:.3f},{b[2] - b[0]:.3f},{b[3] - b[1]:.3f},"
                f"{s:.4f},-1,-1,-1"
            )
    write_text(path, "\n".join(lines) + "\n")


# --- dispatch ---------------------------------------------------------------------------------------
def read_detections(path, width: int | None = None, height: int | None = None, names=None) -> DetectionSet:
    """Read COCO JSON (``.json``), MOTChallenge (``.csv`` / ``.txt`` with commas) or YOLO txt (a folder or
    a ``.txt`` with spaces; needs the image size)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: detections file does not exist")
    if path.is_file() and path.suffix.lower() == ".json":
        return read_coco(path)
    if path.is_file():
        head = next(
            (
                ln
                for ln in read_text(path, "detections file").splitlines()
                if ln.strip() and not ln.startswith("#")
            ),
            "",
        )
        if "," in head:
            return read_mot(path)
    if width is None or height is None:
        raise InputError(f"{path}: YOLO detections are normalized; the image size is needed")
    return read_yolo(path, width, height, names)


def _read_json(path: Path):
    if not path.is_file():
        raise InputError(f"{path}: file does not exist")
    return read_json(path, "detections file")


def _list(data: dict, key: str, path) -> list:
    v = data.get(key) or []
    if not isinstance(v, list):
        raise InputError(f"{path}: '{key}' must be a list, got {type(v).__name__}")
    return v
