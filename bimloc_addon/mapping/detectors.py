"""Detectors that turn a BGR frame into :class:`FrameDetections` (pixel-edge boxes).

- :class:`HogPeopleDetector`: OpenCV's built-in HOG + linear SVM people detector (no download).
- :class:`YoloOnnxDetector`: a YOLOv8/YOLO11 detection model exported to ONNX by the user, run with
  cv2.dnn. Its output is ``[1, 4 + nc, N]``: per candidate, box centre x, y, width, height in the
  letterboxed input's pixels, then ``nc`` class scores; decoded with a score threshold and per-class NMS.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..compat import hog_people_detector
from ..errors import InputError
from ..formats.detections import COCO80, FrameDetections


class HogPeopleDetector:
    """cv2.HOGDescriptor's default people detector; boxes of upright people >= ~64x128 px."""

    name = "hog"

    def __init__(
        self, win_stride: int = 8, scale: float = 1.05, min_score: float = 0.3, max_width: int = 960
    ):
        self.hog = hog_people_detector()
        self.win_stride, self.scale, self.min_score, self.max_width = win_stride, scale, min_score, max_width

    def __call__(self, image: np.ndarray, frame: int = 0, timestamp: float | None = None) -> FrameDetections:
        import cv2

        s = min(1.0, self.max_width / image.shape[1])  # HOG cost grows with pixels: detect at <= max_width
        img = cv2.resize(image, None, fx=s, fy=s, interpolation=cv2.INTER_AREA) if s < 1 else image
        rects, weights = self.hog.detectMultiScale(
            img, winStride=(self.win_stride, self.win_stride), padding=(8, 8), scale=self.scale
        )
        rects = np.asarray(rects, dtype=np.float64).reshape(-1, 4)
        weights = np.asarray(weights, dtype=np.float64).reshape(-1)
        keep = weights >= self.min_score
        rects, weights = rects[keep] / s, weights[keep]
        boxes = np.column_stack(
            [rects[:, 0], rects[:, 1], rects[:, 0] + rects[:, 2], rects[:, 1] + rects[:, 3]]
        )
        return FrameDetections(frame, boxes, ["person"] * len(boxes), weights, None, timestamp, source="hog")


def letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resize keeping the aspect ratio into a size x size canvas (grey 114 borders, centred).
    Returns the canvas, the scale and the (x, y) padding in input pixels."""
    import cv2

    h, w = image.shape[:2]
    s = min(size / w, size / h)
    nw, nh = int(round(w * s)), int(round(h * s))
    px, py = (size - nw) / 2.0, (size - nh) / 2.0
    canvas = np.full((size, size, 3), 114, dtype=np.uint8)
    left, top = int(round(px - 0.1)), int(round(py - 0.1))
    canvas[top : top + nh, left : left + nw] = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR)
    return canvas, s, (float(left), float(top))


def decode_yolo(
    output: np.ndarray,
    scale: float,
    pad: tuple[float, float],
    names,
    score_min: float = 0.25,
    nms_iou: float = 0.45,
    image_size: tuple[int, int] | None = None,
):
    """YOLOv8/11 raw output [1, 4 + nc, N] -> (boxes (K, 4) pixel-edge in the original image, class names,
    scores), after a score threshold and per-class NMS (cv2.dnn.NMSBoxesBatched)."""
    import cv2

    out = np.asarray(output, dtype=np.float32)
    if out.ndim != 3 or out.shape[0] != 1 or out.shape[1] < 5:
        raise InputError(f"YOLO output must be [1, 4 + classes, N], got {list(out.shape)}")
    pred = out[0].T  # (N, 4 + nc)
    scores_all = pred[:, 4:]
    cls = np.argmax(scores_all, axis=1)
    score = scores_all[np.arange(len(pred)), cls]
    keep = score >= score_min
    pred, cls, score = pred[keep], cls[keep], score[keep]
    if not len(pred):
        return np.zeros((0, 4)), [], np.zeros(0)
    cx, cy, w, h = pred[:, 0], pred[:, 1], pred[:, 2], pred[:, 3]
    xywh = np.column_stack([cx - w / 2, cy - h / 2, w, h]).astype(np.float64)
    idx = cv2.dnn.NMSBoxesBatched(
        xywh.tolist(), score.astype(float).tolist(), cls.astype(int).tolist(), score_min, nms_iou
    )
    idx = np.asarray(idx, dtype=np.int64).reshape(-1)
    idx = idx[np.argsort(-score[idx])]
    b = xywh[idx]
    boxes = np.column_stack(
        [
            (b[:, 0] - pad[0]) / scale,
            (b[:, 1] - pad[1]) / scale,
            (b[:, 0] + b[:, 2] - pad[0]) / scale,
            (b[:, 1] + b[:, 3] - pad[1]) / scale,
        ]
    )
    if image_size is not None:
        boxes[:, [0, 2]] = boxes[:, [0, 2]].clip(0, image_size[0])
        boxes[:, [1, 3]] = boxes[:, [1, 3]].clip(0, image_size[1])
    n = len(names)
    return boxes, [names[c] if c < n else str(c) for c in cls[idx]], score[idx].astype(np.float64)


class YoloOnnxDetector:
    """A YOLOv8/YOLO11 ONNX detection model (the user's file) run with cv2.dnn on the CPU."""

    name = "yolo-onnx"

    def __init__(
        self, path, input_size: int = 640, names=None, score_min: float = 0.25, nms_iou: float = 0.45
    ):
        import cv2

        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: ONNX model does not exist")
        try:
            self.net = cv2.dnn.readNetFromONNX(str(path))
        except cv2.error as exc:
            raise InputError(f"{path}: OpenCV cannot load this ONNX model ({exc.err.strip()})") from None
        self.path, self.input_size = path, int(input_size)
        self.names = list(names) if names is not None else list(COCO80)
        self.score_min, self.nms_iou = score_min, nms_iou

    def __call__(self, image: np.ndarray, frame: int = 0, timestamp: float | None = None) -> FrameDetections:
        import cv2

        canvas, scale, pad = letterbox(image, self.input_size)
        blob = cv2.dnn.blobFromImage(canvas, 1 / 255.0, (self.input_size, self.input_size), swapRB=True)
        self.net.setInput(blob)
        try:
            out = self.net.forward()
        except cv2.error as exc:
            raise InputError(
                f"{self.path}: the model failed on a {self.input_size}x{self.input_size} input "
                f"({exc.err.strip()})"
            ) from None
        boxes, classes, scores = decode_yolo(
            out, scale, pad, self.names, self.score_min, self.nms_iou, (image.shape[1], image.shape[0])
        )
        return FrameDetections(frame, boxes, classes, scores, None, timestamp, source=self.name)
