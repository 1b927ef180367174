"""Keyframes from a video or an image folder, sampled every N seconds and given poses from a trajectory.

Image folders have a TUM-style ``rgb.txt`` (``timestamp filename`` lines, '#' comments) or images named by
their timestamp in seconds (``1305031102.175304.png``). A video's frame k is at ``k / fps`` seconds plus
``start_s``. Each keyframe time ``t`` (camera clock) looks up the trajectory at ``t + clock_offset_s``:
the nearest pose within ``tolerance_s``, else interpolated between neighbours (Trajectory.pose_at).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from .file_list import read_file_list, timestamp_named
from .trajectory import Trajectory

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")


@dataclass
class Keyframe:
    timestamp: float  # camera clock, seconds
    image: str  # image file (written for videos)
    frame_index: int  # index in the video or the image list
    pose: np.ndarray | None = None  # camera-to-world T_wc, None when no pose could be associated
    how: str | None = None  # 'nearest' | 'interpolated' | None
    gap_s: float = float("nan")  # time to the nearest trajectory pose


def list_images(folder) -> list[tuple[float, Path]]:
    """(timestamp, path) of every image, sorted: from rgb.txt when present, else from the file names."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: image folder does not exist")
    index = folder / "rgb.txt"
    if index.is_file():
        return read_file_list(index, "image", must_exist=False)  # read later, naming the file
    out = timestamp_named(folder, IMAGE_SUFFIXES, "image")
    if not out:
        raise InputError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)}) and no rgb.txt")
    return out


def sample_every(timestamps, every_s: float) -> list[int]:
    """Indices of the first timestamp and each next one at least ``every_s`` after the last kept."""
    if every_s < 0:
        raise InputError(f"sampling interval must be >= 0 s, not {every_s}")
    keep, last = [], -np.inf
    for i, t in enumerate(timestamps):
        if t - last >= every_s - 1e-9:
            keep.append(i)
            last = t
    return keep


def folder_keyframes(folder, every_s: float = 1.0) -> list[Keyframe]:
    images = list_images(folder)
    keep = sample_every([t for t, _ in images], every_s)
    return [Keyframe(images[i][0], str(images[i][1]), i) for i in keep]


def video_keyframes(path, out_dir, every_s: float = 1.0, start_s: float = 0.0,
                    image_format: str = "jpg") -> list[Keyframe]:
    """Decode ``path`` with cv2 and write every ``every_s``-th second's frame to ``out_dir``."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: video file does not exist")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise InputError(f"{path}: OpenCV cannot open this video")
    fps = cap.get(cv2.CAP_PROP_FPS)
    if not fps or not np.isfinite(fps) or fps <= 0:
        cap.release()
        raise InputError(f"{path}: the video reports no frame rate")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    frames, k, last = [], 0, -np.inf
    try:
        while cap.grab():
            t = start_s + k / fps
            if t - last >= every_s - 1e-9:
                ok, img = cap.retrieve()
                if not ok:
                    raise InputError(f"{path}: frame {k} cannot be decoded")
                name = out_dir / f"{path.stem}_{k:06d}.{image_format}"
                cv2.imwrite(str(name), img)
                frames.append(Keyframe(t, str(name), k))
                last = t
            k += 1
    finally:
        cap.release()
    if not frames:
        raise InputError(f"{path}: no frames could be read")
    return frames


def associate_keyframes(keyframes: list[Keyframe], traj: Trajectory, clock_offset_s: float = 0.0,
                        tolerance_s: float = 0.02, max_gap_s: float = 0.5,
                        camera_to_body: np.ndarray | None = None) -> dict:
    """Give each keyframe a pose from ``traj`` (a body trajectory when ``camera_to_body`` is given).
    Returns a report: counts per association kind and the largest time gap to a trajectory pose."""
    ts = traj.timestamps
    gaps = []
    for kf in keyframes:
        t = kf.timestamp + clock_offset_s
        j = int(np.clip(np.searchsorted(ts, t), 1, len(ts) - 1)) if len(ts) > 1 else 0
        kf.gap_s = float(min(abs(ts[j] - t), abs(ts[j - 1] - t))) if len(ts) > 1 else float(abs(ts[0] - t))
        pose, kf.how = traj.pose_at(t, tolerance_s, max_gap_s)
        kf.pose = None if pose is None else (pose @ camera_to_body if camera_to_body is not None else pose)
        gaps.append(kf.gap_s)
    hows = [kf.how for kf in keyframes]
    intervals = np.diff([kf.timestamp for kf in keyframes])
    return {"keyframes": len(keyframes), "nearest": hows.count("nearest"),
            "interpolated": hows.count("interpolated"), "unmatched": hows.count(None),
            "largest_gap_s": float(max(gaps)) if gaps else float("nan"),
            "largest_keyframe_interval_s": float(intervals.max()) if len(intervals) else 0.0,
            "clock_offset_s": float(clock_offset_s)}
