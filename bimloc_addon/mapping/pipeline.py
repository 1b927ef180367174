"""Frame by frame: detections -> floor positions -> correction -> tracks -> rows of OBJECTS.csv.

:class:`ObjectPlacer.step` processes one frame and is what both the batch command and the live Blender
operator call. OBJECTS.csv columns: ``frame, timestamp, track_id, class, x, y, z, error_m`` (BIM frame,
metres; ``error_m`` the 1-sigma position uncertainty), one row per placed detection per frame.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..fileio import write_json, write_text
from ..formats.detections import FrameDetections
from .correction import Correction
from .place import OK, ObjectMapper
from .tracking import IouTracker

COLUMNS = ("frame", "timestamp", "track_id", "class", "x", "y", "z", "error_m")


@dataclass
class ObjectRow:
    frame: int
    timestamp: float
    track_id: int
    cls: str
    xyz: np.ndarray
    error_m: float


@dataclass
class FrameResult:
    frame: int
    timestamp: float
    rows: list[ObjectRow]
    skipped: list[dict]  # {"frame", "index", "class", "box", "reason"}


@dataclass
class PlacementLog:
    rows: list[ObjectRow] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    n_frames: int = 0

    def add(self, result: FrameResult) -> None:
        self.rows += result.rows
        self.skipped += result.skipped
        self.n_frames += 1

    def tracks(self) -> dict[int, dict]:
        """track id -> {"class", "frames", "timestamps", "positions" (K, 3)}."""
        out: dict[int, dict] = {}
        for r in self.rows:
            t = out.setdefault(r.track_id, {"class": r.cls, "frames": [], "timestamps": [], "positions": []})
            t["frames"].append(r.frame)
            t["timestamps"].append(r.timestamp)
            t["positions"].append(r.xyz)
        for t in out.values():
            t["positions"] = np.array(t["positions"])
        return out


_REASONS = {
    "outside": "reference point outside the image (or the box is clipped by its bottom edge)",
    "no_floor": "the ray through the box's bottom never meets the floor",
}


class ObjectPlacer:
    """Mapper + optional correction + tracker; ``step`` handles one frame's detections."""

    def __init__(
        self, mapper: ObjectMapper, correction: Correction | None = None, tracker: IouTracker | None = None
    ):
        self.mapper = mapper
        self.correction = correction or Correction()
        self.tracker = tracker or IouTracker()

    def step(self, dets: FrameDetections, timestamp: float | None = None) -> FrameResult:
        ts = float(
            timestamp
            if timestamp is not None
            else (dets.timestamp if dets.timestamp is not None else dets.frame)
        )
        pl = self.mapper.place(dets.boxes, dets.classes)
        pos = pl.positions.copy()
        ok = pl.ok
        if ok.any() and self.correction.model != "none":
            pos[ok, :2] = self.correction.apply(pos[ok, :2])
        ids, smooth = self.tracker.update(dets.frame, ts, dets.boxes, dets.classes, pos, dets.track_ids)
        rows = [
            ObjectRow(dets.frame, ts, int(ids[i]), dets.classes[i], smooth[i], float(pl.error_m[i]))
            for i in np.flatnonzero(ok)
        ]
        skipped = [
            {
                "frame": dets.frame,
                "index": int(i),
                "class": dets.classes[i],
                "box": [round(float(v), 2) for v in dets.boxes[i]],
                "reason": _REASONS[pl.status[i]],
            }
            for i in np.flatnonzero(pl.status != OK)
        ]
        return FrameResult(dets.frame, ts, rows, skipped)


def rows_to_csv(rows: list[ObjectRow]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow(
            [
                r.frame,
                f"{r.timestamp:.6f}",
                r.track_id,
                r.cls,
                f"{r.xyz[0]:.5f}",
                f"{r.xyz[1]:.5f}",
                f"{r.xyz[2]:.5f}",
                f"{r.error_m:.5f}",
            ]
        )
    return buf.getvalue()


def write_objects_csv(path, rows: list[ObjectRow]) -> None:
    write_text(path, rows_to_csv(rows))


def write_objects_json(path, log: PlacementLog, extra: dict | None = None) -> None:
    tracks = {
        str(k): {
            "class": v["class"],
            "frames": v["frames"],
            "timestamps": v["timestamps"],
            "positions": np.round(v["positions"], 5),
        }
        for k, v in log.tracks().items()
    }
    write_json(
        path,
        {
            **(extra or {}),
            "n_frames": log.n_frames,
            "n_rows": len(log.rows),
            "skipped": log.skipped,
            "tracks": tracks,
        },
    )


def read_objects_csv(path) -> list[ObjectRow]:
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: objects file does not exist")
    rows = []
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != COLUMNS:
            raise InputError(f"{path}:1: expected the header {','.join(COLUMNS)}")
        for lineno, r in enumerate(reader, 2):
            try:
                rows.append(
                    ObjectRow(
                        int(r[0]),
                        float(r[1]),
                        int(r[2]),
                        r[3],
                        np.array([float(r[4]), float(r[5]), float(r[6])]),
                        float(r[7]),
                    )
                )
            except (ValueError, IndexError):
                raise InputError(
                    f"{path}:{lineno}: expected {len(COLUMNS)} values ({', '.join(COLUMNS)})"
                ) from None
    return rows
