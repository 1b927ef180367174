"""Setting up a fixed camera's object placement, and a frame-by-frame session around it.

:func:`build_placer` reads CAMERA.json (pose from the file or solvePnP on surveyed floor points), the floor
(IFC slabs or a plane), footprints and an optional correction fitted on the surveyed points.
:class:`LiveSession` feeds one frame at a time (from detection files, or a detector on a frame source)
through the placer: its ``step()`` is what the live Blender operator calls from its timer.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..formats.camera_file import FixedCamera, read_camera_file
from ..formats.detections import DetectionSet, FrameDetections, read_detections
from .calibration import SurveyedPoints, pose_from_floor_points, read_points
from .correction import MODELS, Correction, select_correction
from .floor import PlaneFloor, load_floor
from .footprints import Footprints, read_classes
from .pipeline import FrameResult, ObjectPlacer, PlacementLog
from .place import ObjectMapper
from .tracking import IouTracker


@dataclass
class PlacerSetup:
    camera: FixedCamera
    placer: ObjectPlacer
    report: dict = field(default_factory=dict)


def build_placer(
    camera_path,
    model_path=None,
    floor_z: float = 0.0,
    calibration=None,
    classes=None,
    storey: str | None = None,
    models=MODELS,
    smoothing: float = 1.0,
    pixel_sigma_px: float = 1.0,
) -> PlacerSetup:
    """``calibration``: a POINTS.csv path or SurveyedPoints (solvePnP when the camera file has no pose,
    else the correction is fitted on them)."""
    cam = read_camera_file(camera_path)
    report: dict = {"camera": str(camera_path)}
    points = (
        calibration
        if isinstance(calibration, SurveyedPoints) or not calibration
        else read_points(calibration)
    )
    points = points or None
    pose_from_points = cam.T_wc is None
    if pose_from_points:
        if points is None:
            raise InputError(
                f"{camera_path}: no camera pose ('T_wc', or 'position' with yaw/pitch/roll) and no "
                "surveyed floor points (--calibration POINTS.csv) to solve it from"
            )
        cam.T_wc, rms = pose_from_floor_points(cam.intrinsics, points.pixels, points.world)
        report["pose"] = {"from": f"solvePnP on {len(points.world)} surveyed points", "rms_px": rms}
    else:
        report["pose"] = {"from": "camera file"}
    floor = load_floor(model_path, cam.T_wc[:3, 3], storey) if model_path else PlaneFloor(floor_z)
    report["floor"] = floor.description
    footprints = read_classes(classes) if classes else Footprints()
    mapper = ObjectMapper(cam.intrinsics, cam.T_wc, floor, footprints, pixel_sigma_px=pixel_sigma_px)
    correction = Correction()
    if points is not None and not pose_from_points:
        est = mapper.floor_points(points.pixels)
        good = np.isfinite(est).all(axis=1)
        if good.sum() >= 3:
            correction = select_correction(est[good, :2], points.world[good, :2], models)
            report["correction"] = correction.to_dict()
    tracker = IouTracker(alpha=smoothing, beta=0.0 if smoothing >= 1.0 else 0.3 * smoothing**2)
    return PlacerSetup(cam, ObjectPlacer(mapper, correction, tracker), report)


NOT_READY = "not ready"  # step(block=False) while the background reader has no frame yet


class LiveSession:
    """One frame per ``step()``: detections for it (from a DetectionSet, or ``detector(image)`` on the next
    frame of ``frames``), placed, corrected and tracked. ``step()`` returns None when the input ends.

    With ``background=True`` a reader thread decodes frames and runs the detector ahead (cv2 releases the
    GIL), up to ``queue_size`` frames; ``step(block=False)`` then returns :data:`NOT_READY` instead of
    waiting, so a UI timer never blocks on a slow detector. Placement and tracking stay on the caller's
    thread. ``stop()`` ends the reader.
    """

    def __init__(
        self,
        placer: ObjectPlacer,
        frames: Iterator | None = None,
        detections: DetectionSet | None = None,
        detector: Callable | None = None,
        background: bool = False,
        queue_size: int = 4,
    ):
        if detector is not None and frames is None:
            raise InputError("a detector needs frames (a video file, image folder or camera device)")
        if detector is None and detections is None:
            raise InputError("give detections or a detector with frames")
        self.placer, self.frames, self.detector = placer, frames, detector
        self._by_frame = detections.by_frame() if detections is not None else {}
        self.first_frame = detections.first_frame if detections is not None else 0
        self.log = PlacementLog()
        self.last_image: np.ndarray | None = None
        self.last_result: FrameResult | None = None
        self._inputs = self._read()
        self._queue = self._thread = None
        self._stopped = threading.Event()
        if background:
            self._queue = queue.Queue(maxsize=queue_size)
            self._thread = threading.Thread(target=self._produce, name="bimloc-live-reader", daemon=True)
            self._thread.start()

    def _read(self):
        """(detections, timestamp, image) per frame, in order."""
        if self.frames is None:
            for frame in sorted(self._by_frame):
                yield self._by_frame[frame], None, None
            return
        for index, ts, image in self.frames:
            if self.detector is not None:
                dets = self.detector(image, index, ts)
            else:
                frame = index + self.first_frame  # the detection file's number of this frame
                dets = self._by_frame.get(frame) or FrameDetections(frame, np.zeros((0, 4)), [], None, None)
            yield dets, ts, image

    def _produce(self) -> None:
        try:
            for item in self._inputs:
                if not self._put(item):
                    return
            self._put(None)
        except BaseException as exc:  # handed to the caller's thread by step()
            self._put(exc)

    def _put(self, item) -> bool:
        """Queue ``item`` unless the session stops first."""
        while not self._stopped.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def step(self, block: bool = True):
        """Process the next frame: its FrameResult, None when the input has ended, or NOT_READY."""
        if self._queue is None:
            item = next(self._inputs, None)
        else:
            try:
                item = self._queue.get(block=block)
            except queue.Empty:
                return NOT_READY
            if isinstance(item, BaseException):
                raise item
        if item is None:
            return None
        dets, ts, image = item
        self.last_image = image
        result = self.placer.step(dets, ts)
        self.log.add(result)
        self.last_result = result
        return result

    def stop(self) -> None:
        self._stopped.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def run(self, progress=None, total: int = 0) -> PlacementLog:
        while self.step() is not None:
            if progress is not None:
                progress(self.log.n_frames, total, "placing objects")
        return self.log


def open_detections(spec: str, width: int, height: int, names=None):
    """``spec``: a detections file/folder, ``hog`` or a YOLO ``.onnx`` model (the last two run on frames).
    Returns (DetectionSet or None, detector or None)."""
    from .detectors import HogPeopleDetector, YoloOnnxDetector

    if spec == "hog":
        return None, HogPeopleDetector()
    if str(spec).lower().endswith(".onnx"):
        return None, YoloOnnxDetector(Path(spec), names=names)
    return read_detections(spec, width, height, names), None
