"""Frames as they arrive: a video file, an image folder or a camera device (cv2.VideoCapture).

``open_frames(source)`` returns an iterator of ``(frame_index, timestamp_s, image_bgr)``. An image folder
uses its TUM-style ``rgb.txt`` (``timestamp filename``) when present, else its images sorted by name with
the timestamp taken from the file name when it is a number (else index / fps). A device is ``0``, ``1`` …
or ``device:N``. Frames are read one at a time, never all at once.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import InputError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def folder_frames(folder, fps: float = 25.0) -> list[tuple[int, float, Path]]:
    """(index, timestamp s, path) of an image folder's frames, in order."""
    folder = Path(folder)
    rgb = folder / "rgb.txt"
    if not rgb.is_file() and (folder.parent / "rgb.txt").is_file() and folder.name == "frames":
        rgb = folder.parent / "rgb.txt"
    out = []
    if rgb.is_file():
        for lineno, line in enumerate(rgb.read_text(encoding="utf-8").splitlines(), 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            parts = s.split()
            try:
                ts = float(parts[0])
                name = parts[1]
            except (ValueError, IndexError):
                raise InputError(f"{rgb}:{lineno}: expected 'timestamp filename', got {s!r}") from None
            p = rgb.parent / name
            out.append((len(out), ts, p))
        return out
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}) and no rgb.txt")
    for i, p in enumerate(files):
        m = re.fullmatch(r"\d+(\.\d+)?", p.stem)
        out.append((i, float(p.stem) if m else i / fps, p))
    return out


def open_frames(source, fps: float = 25.0) -> Iterator[tuple[int, float, np.ndarray]]:
    """Iterate the frames of a video file, image folder or camera device as they arrive."""
    import cv2

    s = str(source)
    dev = re.fullmatch(r"(?:device:)?(\d+)", s)
    path = Path(s)
    if path.is_dir():
        return _folder_iter(folder_frames(path, fps))
    if dev and not path.exists():
        cap = cv2.VideoCapture(int(dev.group(1)))
        if not cap.isOpened():
            raise InputError(f"camera device {dev.group(1)} cannot be opened")
        return _capture_iter(cap, fps, live=True)
    if not path.is_file():
        raise InputError(f"{path}: no such video file, image folder or camera device")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"{path}: OpenCV cannot open this video")
    return _capture_iter(cap, cap.get(cv2.CAP_PROP_FPS) or fps, live=False)


def _folder_iter(items):
    import cv2

    for i, ts, p in items:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(f"{p}: cannot read this image")
        yield i, ts, img


def _capture_iter(cap, fps: float, live: bool):
    import time

    import cv2

    t0 = time.monotonic()
    i = 0
    try:
        while True:
            ok, img = cap.read()
            if not ok:
                return
            if live:
                ts = time.monotonic() - t0
            else:
                ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                ts = ms / 1000.0 if ms and ms > 0 else i / fps
            yield i, ts, img
            i += 1
    finally:
        cap.release()
