"""Detection readers (YOLO, COCO, MOT), CAMERA.json, frame sources and detectors (YOLO ONNX, HOG)."""

import json
import math

import cv2
import numpy as np
import pytest

from bimloc_addon.camera import Intrinsics
from bimloc_addon.errors import InputError
from bimloc_addon.formats.camera_file import FixedCamera, read_camera_file, write_camera_file
from bimloc_addon.formats.detections import (
    COCO80,
    DetectionSet,
    FrameDetections,
    edge_to_pixel_centre,
    read_coco,
    read_detections,
    read_mot,
    read_yolo,
    write_coco,
    write_mot,
    write_yolo,
)
from bimloc_addon.mapping.detectors import HogPeopleDetector, YoloOnnxDetector, decode_yolo, letterbox
from bimloc_addon.mapping.frames import open_frames
from bimloc_addon.transforms import pose_from_yaw_pitch_roll


def _dets(width=640, height=480):
    rng = np.random.default_rng(1)
    frames = []
    for f in (0, 1, 5):
        x0 = rng.uniform(0, 500, 4)
        y0 = rng.uniform(0, 300, 4)
        boxes = np.column_stack([x0, y0, x0 + rng.uniform(10, 100, 4), y0 + rng.uniform(20, 150, 4)])
        frames.append(
            FrameDetections(
                f,
                boxes,
                ["person", "person", "traffic cone", "chair"],
                rng.uniform(0.3, 1, 4),
                np.arange(4) + 10 * f,
                f * 0.04,
            )
        )
    return DetectionSet(frames, width, height)


def test_coco_round_trip_keeps_edges_frames_times_and_ids(tmp_path):
    d = _dets()
    write_coco(tmp_path / "d.json", d)
    back = read_coco(tmp_path / "d.json")
    assert [f.frame for f in back.frames] == [0, 1, 5] and back.width == 640
    for a, b in zip(d.frames, back.frames, strict=True):
        assert np.abs(a.boxes - b.boxes).max() < 1e-9
        assert a.classes == b.classes and list(a.track_ids) == list(b.track_ids)
        assert b.timestamp == pytest.approx(a.timestamp)
    assert read_detections(tmp_path / "d.json").n_boxes == 12


def test_yolo_round_trip_is_normalized_to_the_image(tmp_path):
    d = _dets()
    names = ["person", "chair", "traffic cone"]
    write_yolo(tmp_path / "yolo", d, names)
    line = (tmp_path / "yolo" / "frame_000000.txt").read_text().splitlines()[0].split()
    b = d.frames[0].boxes[0]
    assert float(line[1]) == pytest.approx((b[0] + b[2]) / 2 / 640, abs=1e-8)
    back = read_yolo(tmp_path / "yolo", 640, 480)  # names from classes.txt
    assert [f.frame for f in back.frames] == [0, 1, 5]
    for a, c in zip(d.frames, back.frames, strict=True):
        assert np.abs(a.boxes - c.boxes).max() < 1e-4 and a.classes == c.classes


def test_mot_counts_pixels_from_one(tmp_path):
    d = _dets()
    write_mot(tmp_path / "gt.txt", d)
    first = (tmp_path / "gt.txt").read_text().splitlines()[0].split(",")
    assert float(first[2]) == pytest.approx(d.frames[0].boxes[0, 0] + 1, abs=1e-3)
    back = read_detections(tmp_path / "gt.txt")
    assert np.abs(back.frames[0].boxes - d.frames[0].boxes).max() < 1e-3
    assert list(back.frames[2].track_ids) == [50, 51, 52, 53]
    # MOT's top-left pixel (1, 1) is the pixel whose centre OpenCV calls (0, 0).
    (tmp_path / "one.csv").write_text("1,1,1,1,1,1,1,-1,-1,-1\n")
    box = read_mot(tmp_path / "one.csv").frames[0].boxes[0]
    assert list(box) == [0, 0, 1, 1]
    assert list(edge_to_pixel_centre(0.5 * (box[:2] + box[2:]))) == [0.0, 0.0]


@pytest.mark.parametrize(
    "name, text, where, what",
    [
        ("bad.txt", "0 0.5 0.5 0.1\n", "bad.txt:1", "class cx cy w h"),
        ("bad2.txt", "0 0.5 0.5 0.1 0.1\n0 0.5 x 0.1 0.1\n", "bad2.txt:2", "class cx cy w h"),
        ("big.txt", "0 12 30 5 5\n", "big.txt:1", "normalized"),
        ("cls.txt", "99 0.5 0.5 0.1 0.1\n", "cls.txt:1", "class id 99"),
    ],
)
def test_bad_yolo_names_file_and_line(tmp_path, name, text, where, what):
    (tmp_path / name).write_text(text)
    with pytest.raises(InputError, match=what) as exc:
        read_yolo(tmp_path / name, 640, 480, names=["person"])
    assert where in str(exc.value)


def test_bad_mot_and_coco_name_file_and_line(tmp_path):
    (tmp_path / "m.csv").write_text("1,1,10,10,5,5,1\n2,1,abc,10,5,5,1\n")
    with pytest.raises(InputError, match=r"m\.csv:2: 'bb_left' must be a number"):
        read_mot(tmp_path / "m.csv")
    (tmp_path / "c.json").write_text('{"images": [],\n "annotations": [\n  {"image_id": 1, "bbox": [1, 2]\n')
    with pytest.raises(InputError, match=r"c\.json:\d+: not valid JSON"):
        read_coco(tmp_path / "c.json")
    (tmp_path / "c2.json").write_text(
        json.dumps({"annotations": [{"image_id": 1, "bbox": [1, 2, 3, 4]}, {"image_id": 1, "bbox": [1, 2]}]})
    )
    with pytest.raises(InputError, match=r"c2\.json: annotations\[1\] needs 'image_id' and 'bbox'"):
        read_coco(tmp_path / "c2.json")
    with pytest.raises(InputError, match="image size"):
        (tmp_path / "y.txt").write_text("0 0.5 0.5 0.1 0.1\n")
        read_detections(tmp_path / "y.txt")


def test_coco_results_list_uses_coco80_names(tmp_path):
    (tmp_path / "r.json").write_text(
        json.dumps(
            [{"image_id": 3, "category_id": 10, "bbox": [1, 2, 3, 4], "score": 0.7, "notes": "ignored"}]
        )
    )
    d = read_coco(tmp_path / "r.json")
    assert d.frames[0].frame == 3 and d.frames[0].classes == ["traffic light"] and COCO80[0] == "person"
    assert list(d.frames[0].boxes[0]) == [1, 2, 4, 6]


def test_camera_file_pose_forms_and_unknown_keys(tmp_path):
    intr = Intrinsics.from_fov(1920, 1080, 47.0, model="opencv", coeffs=(-0.1, 0.02, 0, 0, 0))
    T = pose_from_yaw_pitch_roll([1, 2, 1.87], math.radians(30), math.radians(-22), math.radians(2))
    write_camera_file(tmp_path / "c.json", FixedCamera(intr, T, "cam A"))
    cam = read_camera_file(tmp_path / "c.json")
    assert np.abs(cam.T_wc - T).max() < 1e-12 and cam.intrinsics == intr and cam.name == "cam A"
    d = json.loads((tmp_path / "c.json").read_text())
    del d["T_wc"]
    d["installer"] = {"notes": "mounted on column C4"}
    (tmp_path / "angles.json").write_text(json.dumps(d))
    assert np.abs(read_camera_file(tmp_path / "angles.json").T_wc - T).max() < 1e-9
    del d["position"]
    (tmp_path / "nopose.json").write_text(json.dumps(d))
    assert read_camera_file(tmp_path / "nopose.json").T_wc is None
    d["T_wc"] = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(InputError, match=r"bad\.json: 'T_wc' must be a 4x4"):
        read_camera_file(tmp_path / "bad.json")


def _tiny_yolo_onnx(path, output: np.ndarray, size: int):
    """An ONNX graph with a YOLO-shaped input whose output is a known tensor: const + 0 * mean(input)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=1),
        helper.make_node("Reshape", ["m", "shape3"], ["m3"]),
        helper.make_node("Mul", ["m3", "zero"], ["mz"]),
        helper.make_node("Add", ["mz", "const"], ["output0"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_yolo",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(output.shape))],
        initializer=[
            numpy_helper.from_array(np.array([1, 1, 1], np.int64), "shape3"),
            numpy_helper.from_array(np.zeros((1, 1, 1), np.float32), "zero"),
            numpy_helper.from_array(output.astype(np.float32), "const"),
        ],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def test_yolo_onnx_model_loads_and_decodes_with_letterbox_and_nms(tmp_path):
    size, nc = 64, 3
    # Candidates in the letterboxed 64x64 input: (cx, cy, w, h, scores...).
    cands = [
        (20, 30, 10, 20, 0.9, 0.0, 0.0),  # person
        (21, 30, 10, 20, 0.8, 0.0, 0.0),  # duplicate of it: suppressed by NMS
        (21, 30, 10, 20, 0.0, 0.0, 0.7),  # same box, other class: kept (per-class NMS)
        (45, 35, 8, 8, 0.0, 0.6, 0.0),  # class 1
        (40, 20, 8, 8, 0.1, 0.05, 0.0),
    ]  # below the score threshold
    out = np.zeros((1, 4 + nc, 8), np.float32)
    out[0, :, : len(cands)] = np.array(cands, np.float32).T
    _tiny_yolo_onnx(tmp_path / "tiny.onnx", out, size)
    det = YoloOnnxDetector(tmp_path / "tiny.onnx", input_size=size, names=["person", "cone", "chair"])
    image = np.zeros((96, 128, 3), np.uint8)  # letterbox: scale 0.5, 8 px bars above and below
    canvas, scale, pad = letterbox(image, size)
    assert canvas.shape == (64, 64, 3) and scale == 0.5 and pad == (0.0, 8.0)
    d = det(image, frame=7, timestamp=0.28)
    assert d.frame == 7 and d.timestamp == 0.28
    assert d.classes == ["person", "chair", "cone"]
    assert np.allclose(d.scores, [0.9, 0.7, 0.6], atol=1e-6)
    # person: centre (20, 30) in the canvas -> ((20 - 0) / 0.5, (30 - 8) / 0.5) = (40, 44), 20 x 40 px.
    assert np.allclose(d.boxes[0], [30, 24, 50, 64], atol=1e-4)
    assert np.allclose(
        d.boxes[2], [(41 - 0) / 0.5, (31 - 8) / 0.5, (49 - 0) / 0.5, (39 - 8) / 0.5], atol=1e-4
    )
    with pytest.raises(InputError, match=r"\[1, 4 \+ classes, N\]"):
        decode_yolo(np.zeros((7, 8)), 1.0, (0, 0), ["a"])
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(InputError, match=r"junk\.onnx: OpenCV cannot load"):
        YoloOnnxDetector(tmp_path / "junk.onnx")


def test_hog_detector_runs_without_downloads():
    det = HogPeopleDetector()
    d = det(np.full((480, 640, 3), 128, np.uint8), frame=3)
    assert d.frame == 3 and len(d) == 0 and d.boxes.shape == (0, 4)


def test_frames_from_folder_rgb_txt_and_video(tmp_path):
    (tmp_path / "frames").mkdir()
    lines = []
    for i in range(3):
        cv2.imwrite(str(tmp_path / "frames" / f"{i:04d}.png"), np.full((48, 64, 3), 40 * i, np.uint8))
        lines.append(f"{10 + 0.5 * i:.3f} frames/{i:04d}.png")
    (tmp_path / "rgb.txt").write_text("# timestamp filename\n" + "\n".join(lines) + "\n")
    got = list(open_frames(tmp_path / "frames"))
    assert [(i, t) for i, t, _ in got] == [(0, 10.0), (1, 10.5), (2, 11.0)]
    assert got[2][2].shape == (48, 64, 3) and int(got[2][2].mean()) == 80
    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for i in range(5):
        w.write(np.full((48, 64, 3), 50 * i, np.uint8))
    w.release()
    it = open_frames(video)
    first = next(it)  # frames arrive one at a time
    assert first[0] == 0 and first[2].shape == (48, 64, 3)
    rest = list(it)
    assert [i for i, _, _ in rest] == [1, 2, 3, 4]
    assert rest[-1][1] == pytest.approx(0.4, abs=1e-6)
    with pytest.raises(InputError, match="no such video file"):
        open_frames(tmp_path / "missing.mp4")


def test_first_frame_of_the_footage_in_each_format(tmp_path):
    d = _dets()
    write_coco(tmp_path / "d.json", d)
    write_mot(tmp_path / "m.txt", d)
    assert read_coco(tmp_path / "d.json").first_frame == 0  # its lowest image
    assert read_mot(tmp_path / "m.txt").first_frame == 1  # MOT counts frames from 1
    write_yolo(tmp_path / "y", d, ["person", "chair", "traffic cone"])
    assert read_yolo(tmp_path / "y", 640, 480).first_frame == 0
