"""The paper's iterative pose correction (Asadi et al.), in-process on the fast renderer.

Each step renders the BIM at the current pose, detects segments and VPs/VLs in that BIM image (the
rendered view, as the paper does, with the current rotation as prior) and corrects, in this order:
roll, the in-plane rotation (the paper's "pitch"), directly from the horizon angle error
Δθ = atan((VL_bim − VL_key)/(1 + VL_bim·VL_key)); yaw from the x-coordinates of the best horizontal VP
(back-projected with the intrinsics to an angle), applied while they differ by 3% of the image width or
more; tilt likewise from y; location from the image shift between the keyframe's and the BIM view's
edges (phase correlation) back-projected at the BIM view's median depth, once the rotation agrees and
at most 15 cm per step. Stops when all agree.

Frames: camera rotations R ← R·R_axis(angle) about the OpenCV camera axes (x right, y down, z forward).
``render_gray(T_wc) -> (H, W) uint8`` can be replaced (e.g. by a Blender render) to reproduce the
paper's architecture; the default raycasts in this process.
"""

from __future__ import annotations

import time

import numpy as np

from ..render.shade import shaded_image
from ..transforms import axis_rotation
from .frame_result import FrameResult
from .manhattan import ManhattanResult, estimate_from_pose
from .segments import detect_segments

TOL_FRACTION = 0.03
MIN_RESPONSE = 0.1  # phase-correlation peak below which the edge images are taken not to match
MAX_LOCATION_STEP_M = 0.15


def _best_horizontal(key: ManhattanResult, bim: ManhattanResult, vertical_axis: int = 2) -> int | None:
    """The horizontal axis whose VP is nearest the image centre in the keyframe (finite in both)."""
    best, best_score = None, np.inf
    for k in range(3):
        if k == vertical_axis:
            continue
        d = key.vps[k].dir_cam
        if d[2] <= 1e-6 or bim.vps[k].dir_cam[2] <= 1e-6:
            continue
        score = np.hypot(d[0], d[1]) / d[2]
        if score < best_score:
            best, best_score = k, score
    return best


def _edges(gray: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Canny(cv2.GaussianBlur(gray, (5, 5), 1.2), 40, 120).astype(np.float32)


def seed_refine(refiner, image, T_rough: np.ndarray, timestamp: float = 0.0, render_gray=None,
                max_steps: int = 12, tol_fraction: float = TOL_FRACTION):
    """Correct ``T_rough`` from one keyframe by the paper's loop; returns a ``FrameResult``."""
    import cv2

    pin = refiner.pin
    if render_gray is None:
        def render_gray(T):
            return shaded_image(refiner.scene.render(pin, T, outputs=("normal",)))
    segs, key, ms = refiner.detect(image, T_rough)
    res = FrameResult(timestamp, T_rough.copy(), T_rough.copy(), ms=ms, n_segments=len(segs),
                      segments=segs, assignment=key.assignment)
    res.agreement_before = refiner.measure(key, T_rough, res)
    if key.flagged:
        res.flagged, res.reason = True, key.flag_reason
        res.agreement_after = res.agreement_before
        return res
    key_edges = _edges(refiner.pinhole_gray(image))
    T = T_rough.copy()
    ms_render = ms_detect = 0.0
    tol_px = tol_fraction * pin.width
    history = []
    for step in range(max_steps):
        t0 = time.perf_counter()
        gray = render_gray(T)
        t1 = time.perf_counter()
        bim = estimate_from_pose(detect_segments(gray, pin), T[:3, :3], refiner.M)
        t2 = time.perf_counter()
        ms_render += 1e3 * (t1 - t0)
        ms_detect += 1e3 * (t2 - t1)
        res.steps = step + 1
        if bim.flagged:
            note = f"step {step + 1}: BIM view flagged ({bim.flag_reason})"
            res.stages.setdefault("notes", []).append(note)
            break
        # roll from the horizon angle
        a_key, a_bim = key.vls[2].angle_rad(), bim.vls[2].angle_rad()
        d_roll = (a_bim - a_key + np.pi / 2) % np.pi - np.pi / 2
        # yaw and tilt from the best horizontal VP, as angles through the intrinsics
        k = _best_horizontal(key, bim)
        d_yaw = d_tilt = 0.0
        if k is not None:
            dk, db = key.vps[k].dir_cam, bim.vps[k].dir_cam
            d_yaw = np.arctan(db[0] / db[2]) - np.arctan(dk[0] / dk[2])
            d_tilt = np.arctan(dk[1] / dk[2]) - np.arctan(db[1] / db[2])
        yaw_ok = abs(np.tan(d_yaw)) * pin.fx < tol_px
        tilt_ok = abs(np.tan(d_tilt)) * pin.fy < tol_px
        roll_ok = abs(d_roll) < np.radians(0.5)
        # location from the edge images' shift, back-projected at the median depth
        view_depth = refiner.scene.render(pin, T, outputs=()).depth
        z = float(np.median(view_depth[view_depth > 0])) if (view_depth > 0).any() else 3.0
        (dx, dy), response = cv2.phaseCorrelate(key_edges, _edges(gray))
        rotation_ok = roll_ok and yaw_ok and tilt_ok
        shift_ok = np.hypot(dx, dy) < tol_px or response < MIN_RESPONSE
        history.append({"d_roll_deg": float(np.degrees(d_roll)), "d_yaw_deg": float(np.degrees(d_yaw)),
                         "d_tilt_deg": float(np.degrees(d_tilt)), "shift_px": [float(dx), float(dy)]})
        if roll_ok and yaw_ok and tilt_ok and shift_ok:
            break
        R = T[:3, :3]
        if not roll_ok:
            R = R @ axis_rotation("z", d_roll)
        if not yaw_ok:
            R = R @ axis_rotation("y", d_yaw)
        if not tilt_ok:
            R = R @ axis_rotation("x", d_tilt)
        T = T.copy()
        T[:3, :3] = R
        if rotation_ok and not shift_ok:  # location once the rotation agrees (a turn shifts the image too)
            step_m = np.array([dx * z / pin.fx, dy * z / pin.fy, 0.0])
            step_m *= min(1.0, MAX_LOCATION_STEP_M / max(np.linalg.norm(step_m), 1e-12))
            T[:3, 3] = T[:3, 3] + R @ step_m
    res.T_refined = T
    res.stages["seed"] = {"accepted": True, "steps": res.steps, "history": history,
                          "why": f"{res.steps} render-detect-correct steps"}
    res.ms.update({"render": ms_render, "bim_vps": ms_detect})
    res.agreement_after = refiner.measure(key, T, res)
    return res
