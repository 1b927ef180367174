"""Correct rough camera poses against a BIM from one keyframe each: ``direct`` (default) and ``seed``.

``direct``: (1) rotation from the keyframe's segments and the BIM's dominant directions (the detector's
robust SO(3) refinement seeded with the rough rotation), kept when its turn from the rough rotation is
within the rough poses' expected error, or when the BIM's edges explain the keyframe's lines better at it
than at the rough rotation (else the frame is flagged: its lines are clutter, people or as-built changes);
(2) translation, rotation held, unless the BIM explains almost none of the lines (``UNEXPLAINED_PX``), by
point-to-plane ICP of the depth image against the mesh and by per-direction plane offsets
(``depth_planes``) when depth is given, and by matching the BIM's
projected feature edges to the keyframe's segments of the same Manhattan direction, scored two-way
(BIM edges -> segments and segments -> BIM edges) with the edges visible from the rough pose (one
visibility pass per keyframe, edges culled to the view). Each stage is
accepted only when its own residual improves; a flagged frame (too few lines, one direction, clutter)
keeps its rough pose. ``seed``: the paper's iterative correction (``seed.py``).

Frames: poses camera-to-world ``T_wc`` (OpenCV axes, BIM frame, metres); pixels of ``intr.pinhole()``.
Agreement figures between the keyframe and the BIM view rendered at a pose (VPs detected in both images,
as the paper measures them): Δd (px) is the mean distance of the
VPs finite in both (within 10 image widths of the centre), ``delta_vp_deg`` the mean angle between the
three corresponding directions, Δθ (deg) the angle between the two horizons (the VL of the vertical
direction), atan((m_bim − m_key)/(1 + m_bim·m_key)) for slopes m.
"""

from __future__ import annotations

import time

import numpy as np

from ..camera import Intrinsics
from ..render.edges import EdgeModel
from ..render.raycast import MeshScene
from ..render.shade import shaded_image
from ..threads import with_one_blas_thread
from ..transforms import make_pose, rotvec_to_matrix
from .bim_directions import dominant_directions
from .depth_planes import align_planes, depth_points_normals
from .frame_result import FrameResult
from .manhattan import (
    ManhattanResult,
    Thresholds,
    VanishingLine,
    estimate_from_pose,
    rotation_wc_from_manhattan,
)
from .segments import Segments, detect_segments, to_gray
from .translation import (
    align_depth,
    align_edges,
    depth_points,
    depth_rms,
    edge_axes,
    grid_search,
    line_maps,
    reverse_cost,
    segment_samples,
    two_way_cost,
)

METHODS = ("direct", "seed")
# segments -> BIM edge cost (px, truncated at 10, ``Refiner._bim_fit_cost``) at the corrected rotation.
# Measured on walks through the five dev IFCs with clutter, people and a suspended ceiling: correct
# rotations 1.7-10 px (the ceiling hides the BIM's wall tops, furniture adds lines the BIM lacks), so the
# cost cannot tell right from wrong rotations on its own; what separates them is the size of the turn:
# correct ones turned 0.9-5.1° from rough poses 2-5° off, wrong ones 6.2-11.8° (or stayed near the prior).
UNEXPLAINED_PX = 8.0  # above: the BIM explains ~none of the lines; rotation only, translation not fitted
WEAKLY_EXPLAINED_PX = 6.0  # a turn larger than ``expected_rotation_error_deg`` needs a fit below this
WEAK_MAX_MOVE_M = 0.3  # above WEAKLY_EXPLAINED_PX a translation fit may move the camera this far at most
# a translation fit must cut the two-way edge cost by a fifth: rough poses 0.1-0.3 m off cost 10-20 px,
# right fits 0.35-0.78 of that on the walks; fits that kept 0.81 or more of it were 11-25 cm worse
MIN_EDGE_GAIN = 0.8
DEPTH_TRUNCATE_M = 0.03  # depth residuals are truncated here when candidates are compared: points on
# things the BIM lacks (furniture, people, a suspended ceiling) then cost the same at every candidate
# A rotation whose second-best supported direction rests on fewer than THIN_SUPPORT segments must explain
# the image's lines well (segment cost <= THIN_MAX_COST): on the walks and corridors, right ones from
# such thin support cost 0.003-0.14, the two that turned the camera the wrong way 0.42 and 0.52.
THIN_SUPPORT = 4
THIN_MAX_COST = 0.3
AMBIGUITY_RATIO = 1.13  # an edge fit whose rival (another translation) costs < 13% more is not trusted
VERIFY_MOVE_M = 0.2  # a translation fit moving the camera further is checked with its own visibility


def _vl_angle_deg(a: VanishingLine, b: VanishingLine) -> float | None:
    """Signed angle (deg) from line a to line b in the image, wrapped to (-90, 90]; None at infinity."""
    if (a.a == 0 and a.b == 0) or (b.a == 0 and b.b == 0):
        return None
    d = np.degrees(b.angle_rad() - a.angle_rad())
    return float((d + 90.0) % 180.0 - 90.0)


def vp_records(vps) -> list[dict]:
    """VPs as REPORT.json records, by confidence."""
    return [{"axis": vp.axis, "dir_cam": vp.dir_cam.tolist(), "px": None if vp.px is None else vp.px.tolist(),
             "confidence": vp.confidence, "n_segments": vp.n_segments}
            for vp in sorted(vps, key=lambda v: -v.confidence)]


def agreement(key: ManhattanResult, bim: ManhattanResult) -> dict:
    """Δd, delta_vp_deg and Δθ between the keyframe's VPs/VLs and those DETECTED in the BIM view rendered
    at a pose (the paper's measurement; not the analytic prediction, which the direct method matches by
    construction). All three are None when the BIM view has too few lines to measure."""
    out = {"vps_keyframe": vp_records(key.vps), "vps_bim": vp_records(bim.vps), "bim_flag": bim.flag_reason,
           "delta_d_px": None, "delta_vp_deg": None, "delta_theta_deg": None}
    if bim.flagged:
        return out
    dists, angles = [], []
    for k in range(3):
        kv, bv = key.vps[k], bim.vps[k]
        c = abs(float(np.dot(kv.dir_cam, bv.dir_cam)))
        angles.append(np.degrees(np.arccos(min(c, 1.0))))
        if kv.px is not None and bv.px is not None:
            dists.append(float(np.linalg.norm(kv.px - bv.px)))
    theta = _vl_angle_deg(key.vls[2], bim.vls[2])
    out.update({"delta_d_px": float(np.mean(dists)) if dists else None,
                "delta_vp_deg": float(np.mean(angles)),
                "delta_theta_deg": None if theta is None else abs(theta)})
    return out


def _rotation_cost(segs: Segments, R_cam_from_manhattan: np.ndarray, scale_deg: float = 1.5) -> float:
    """Length-weighted truncated-quadratic cost of the segments against their nearest direction."""
    if not len(segs):
        return 0.0
    c = np.sin(np.radians(scale_deg))
    r = np.abs(segs.normals @ R_cam_from_manhattan).min(axis=1)
    return float((segs.lengths * np.minimum((r / c) ** 2, 1.0)).sum() / segs.lengths.sum())


class Refiner:
    """One BIM (raycast scene, feature edges, dominant directions) and one camera; ``refine(...)`` per
    keyframe. ``intr`` is the keyframe camera (distortion allowed); BIM views use its pinhole."""

    def __init__(self, scene: MeshScene, intr: Intrinsics, M_world: np.ndarray | None = None,
                 max_translation_change_m: float = 0.5):
        self.scene = scene
        self.intr = intr
        self.pin = intr.pinhole()
        self.M = dominant_directions(scene.vertices, scene.faces) if M_world is None else np.asarray(M_world)
        self.edges = EdgeModel(scene)
        self.edge_axes = edge_axes(self.edges.edges_world, self.M)
        self._pinhole_maps = None
        self._visible: dict = {}
        self.max_translation_change_m = max_translation_change_m  # larger moves are taken as mislocks
        self.measure_agreement = True  # Δd/Δθ against the rendered BIM view (measurement, not correction)
        self.edge_step_px = 4.0  # spacing of the BIM edge samples in the image
        # the rough poses' rotation error the correction is built for (deg); a larger turn must be backed
        # by the BIM's edges explaining the lines better than at the rough rotation
        self.expected_rotation_error_deg = 6.0

    @classmethod
    def from_model(cls, model, intr: Intrinsics) -> Refiner:
        v, f, e = model.combined()
        return cls(MeshScene(v, f, e), intr)

    def pinhole_gray(self, image) -> np.ndarray:
        """The keyframe as a uint8 grey image of the pinhole camera (undistorted when it has distortion)."""
        import cv2

        gray = to_gray(image)
        if not self.intr.has_distortion:
            return gray
        if self._pinhole_maps is None:
            pin, intr = self.pin, self.intr
            u, v = np.meshgrid(np.arange(pin.width, dtype=np.float64),
                               np.arange(pin.height, dtype=np.float64))
            xn = np.column_stack([(u.ravel() - pin.cx) / pin.fx, (v.ravel() - pin.cy) / pin.fy])
            src = (intr.distort_normalized(xn) * [intr.fx, intr.fy] + [intr.cx, intr.cy])
            src = src.astype(np.float32).reshape(pin.height, pin.width, 2)
            self._pinhole_maps = cv2.convertMaps(src[..., 0], src[..., 1], cv2.CV_16SC2)
        return cv2.remap(gray, *self._pinhole_maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def detect(self, image, T_rough: np.ndarray):
        """Keyframe segments and VPs with the rough rotation as prior; stage times in ms."""
        t0, c0 = time.perf_counter(), time.process_time()
        segs = detect_segments(image, self.intr)
        t1, c1 = time.perf_counter(), time.process_time()
        key = estimate_from_pose(segs, T_rough[:3, :3], self.M)
        t2, c2 = time.perf_counter(), time.process_time()
        return segs, key, {"lines": 1e3 * (t1 - t0), "vps": 1e3 * (t2 - t1),
                           "lines_cpu": 1e3 * (c1 - c0), "vps_cpu": 1e3 * (c2 - c1)}

    def bim_vps(self, T_wc: np.ndarray) -> ManhattanResult:
        """VPs detected in the fast shaded BIM view rendered at ``T_wc`` (the paper's BIM side)."""
        gray = shaded_image(self.scene.render(self.pin, T_wc, outputs=("normal",)))
        return estimate_from_pose(detect_segments(gray, self.pin), T_wc[:3, :3], self.M)

    def measure(self, key: ManhattanResult, T_wc: np.ndarray, res: FrameResult) -> dict:
        """The keyframe/BIM-view agreement at ``T_wc``; its time goes to ``res.ms["evaluate"]``, which is
        measurement, not part of the correction."""
        if not self.measure_agreement:
            return {}
        t0 = time.perf_counter()
        out = agreement(key, self.bim_vps(T_wc))
        res.ms["evaluate"] = res.ms.get("evaluate", 0.0) + 1e3 * (time.perf_counter() - t0)
        return out

    @with_one_blas_thread
    def refine(self, image, T_rough: np.ndarray, timestamp: float = 0.0, depth=None,
               depth_scale: float = 1000.0, method: str = "direct") -> FrameResult:
        if method == "seed":
            from .seed import seed_refine

            return seed_refine(self, image, T_rough, timestamp)
        segs, key, ms = self.detect(image, T_rough)
        res = FrameResult(timestamp, T_rough.copy(), T_rough.copy(), ms=ms, n_segments=len(segs),
                          segments=segs, assignment=key.assignment)
        res.agreement_before = self.measure(key, T_rough, res)
        partial = self._one_direction(key, T_rough) if key.flagged else None
        if key.flagged and partial is None:
            res.flagged, res.reason = True, key.flag_reason
            res.agreement_after = res.agreement_before
            return res
        # (1) rotation
        t0, c0 = time.perf_counter(), time.process_time()
        R_cmn = key.R_cam_from_manhattan if partial is None else partial
        if partial is not None:
            res.partial = True
            res.reason = (f"partial: {key.flag_reason}; only the supported direction is aligned (the "
                          "rotation about it and the translation are kept)")
        maps = line_maps(segs, key.assignment)
        # ONE visibility pass per keyframe, at the rough pose: occlusion depends on the camera centre, and
        # the corrections move it by decimetres; samples that leave the image are dropped when projected
        pe = self.visible_edges(T_rough)
        samples = segment_samples(segs, key.assignment)
        T, partial, bim1 = self._rotation(res, key, segs, maps, samples, pe, T_rough, R_cmn, partial)
        res.ms["rotation"] = 1e3 * (time.perf_counter() - t0)
        res.ms["rotation_cpu"] = 1e3 * (time.process_time() - c0)
        if res.flagged:
            res.agreement_after = res.agreement_before
            return res
        # (2) translation, rotation held: from the edges and, with depth, by ICP; judged by both cues
        if partial is None:
            max_move = self.max_translation_change_m
            if bim1 is not None and bim1 >= WEAKLY_EXPLAINED_PX:
                max_move = min(max_move, WEAK_MAX_MOVE_M)  # few lines are the BIM's: trust small moves only
            T = self._translation(segs, key, T, res, depth, depth_scale, maps, pe, max_move)
        res.T_refined = T
        res.agreement_after = self.measure(key, T, res)
        return res

    def _rotation(self, res, key, segs, maps, samples, pe, T_rough, R_cmn, partial):
        """Judge the VP rotation ``R_cmn`` (camera from Manhattan) against the rough one; records the
        stage in ``res`` (flagging it when a turn beyond ``expected_rotation_error_deg`` is not backed by
        the BIM). Returns (pose with the kept rotation, the partial rotation or None, the segments -> BIM
        edge cost at the new rotation or None)."""
        R_new = rotation_wc_from_manhattan(R_cmn, self.M)
        cost0 = _rotation_cost(segs, T_rough[:3, :3].T @ self.M)
        cost1 = _rotation_cost(segs, R_cmn)
        if cost1 > cost0:
            res.stages["rotation"] = {"accepted": False, "cost_before": cost0, "cost_after": cost1,
                                      "why": f"segment cost would rise {cost0:.3f} -> {cost1:.3f}"}
            return T_rough.copy(), partial, None
        second = sorted(vp.n_segments for vp in key.vps)[-2]  # vps: one per axis
        if partial is None and second < THIN_SUPPORT and cost1 > THIN_MAX_COST:
            why = (f"second direction on {second} segments, and the fit leaves {100 * cost1:.0f}% of the "
                   f"line length unexplained (> {100 * THIN_MAX_COST:.0f}%)")
            res.stages["rotation"] = {"accepted": False, "cost_before": cost0, "cost_after": cost1,
                                      "why": why}
            res.flagged, res.reason = True, f"rotation not trusted: {why}"
            return T_rough.copy(), partial, None
        bim1 = self._bim_fit_cost(maps, samples, pe, make_pose(R_new, T_rough[:3, 3]))
        turn = key.prior_change_deg or 0.0
        stage = {"cost_before": cost0, "cost_after": cost1, "bim_cost_after_px": bim1, "turn_deg": turn}
        if partial is None and turn > self.expected_rotation_error_deg:  # (the cost at the rough pose: 4 ms)
            bim0 = stage["bim_cost_before_px"] = self._bim_fit_cost(maps, samples, pe, T_rough)
            if bim1 >= WEAKLY_EXPLAINED_PX or bim1 >= bim0:
                # a larger turn than rough poses need, and the BIM's edges do not back it: the segments
                # locked onto things the BIM does not have (furniture, people) or onto the wrong structure
                why = (f"turn {turn:.2f}° > {self.expected_rotation_error_deg:.1f}° not backed by the BIM "
                       f"(segments -> BIM edges {bim0:.2f} -> {bim1:.2f} px)")
                res.stages["rotation"] = {"accepted": False, **stage, "why": why}
                res.flagged, res.partial = True, False
                res.reason = (f"rotation not trusted: a {turn:.1f}° turn (rough poses are expected within "
                              f"{self.expected_rotation_error_deg:.0f}°) that the BIM's edges do not explain "
                              "better (clutter, people or as-built changes)")
                return T_rough.copy(), partial, bim1
        if bim1 >= UNEXPLAINED_PX and partial is None:
            partial = R_cmn  # rotation only: the lines are not the BIM's enough to place the camera
            res.partial = True
            res.reason = (f"partial: the BIM's edges explain few of the lines (segments -> BIM edges "
                          f"{bim1:.2f} px >= {UNEXPLAINED_PX}); rotation corrected, translation kept")
        res.stages["rotation"] = {"accepted": True, **stage,
                                  "why": f"segment cost {cost0:.3f} -> {cost1:.3f}, turn {turn:.2f}°, "
                                         f"segments -> BIM edges {bim1:.2f} px"}
        return make_pose(R_new, T_rough[:3, 3]), partial, bim1

    def _one_direction(self, key: ManhattanResult, T_rough: np.ndarray) -> np.ndarray | None:
        """For a frame flagged because only one direction is supported: the prior's Manhattan frame
        turned by the smallest rotation that aligns that direction with its fit (two of three rotation
        degrees of freedom), or None when the flag has another cause."""
        th = Thresholds()
        fitted = key.info.get("rejected_R")
        supported = [vp.axis for vp in key.vps if vp.n_segments >= th.min_vp_segments
                     and vp.support_px >= th.min_vp_length_px and vp.sigma_deg <= th.max_vp_sigma_deg]
        if fitted is None or len(supported) != 1 or not key.flag_reason.startswith("only 1 vanishing"):
            return None
        prior = T_rough[:3, :3].T @ self.M
        k = supported[0]
        a, b = prior[:, k], fitted[:, k] * np.sign(prior[:, k] @ fitted[:, k])
        axis = np.cross(a, b)
        s = np.linalg.norm(axis)
        if s < 1e-12:
            return prior
        angle = np.arctan2(s, float(a @ b))
        if np.degrees(angle) > th.max_prior_change_deg:
            return None
        return rotvec_to_matrix(axis / s * angle) @ prior

    def visible_edges(self, T):
        """Feature-edge samples visible at T, from one visibility pass (``EdgeModel.visible_edges``); the
        last few poses are remembered."""
        key = T.tobytes()
        if key not in self._visible:
            if len(self._visible) > 8:
                self._visible.clear()
            self._visible[key] = self.edges.visible_edges(self.pin, T, step_px=self.edge_step_px)
        return self._visible[key]

    def _bim_fit_cost(self, maps, samples, pe, T, top: int = 3) -> float:
        """How well the BIM explains the keyframe's lines at T's rotation: the least segments -> BIM edges
        cost (``reverse_cost``, px, truncated at 10) over T's translation and the ``top`` best translations
        of a ±30 cm grid (10 cm, BIM edges -> segments); see ``UNEXPLAINED_PX``."""
        off, _ = grid_search(maps, self.edge_axes, pe, self.pin, T, 0.3, 0.1, truncate_px=20.0, top=top)
        best = float("inf")
        for o in np.vstack([np.zeros(3), off]):
            C = T.copy()
            C[:3, 3] += o
            best = min(best, reverse_cost(samples, self.edge_axes, pe, self.pin, C))
        return best

    def _translation(self, segs, key, T, res, depth, depth_scale, maps=None, pe=None, max_move_m=None):
        """Candidates: the rough translation, the edge fit and, with depth, the depth ICP fit, the edge fit
        started from it and the Manhattan plane-offset fit (``depth_planes.align_planes``). The BIM edges
        ``pe`` visible at the rough pose (ONE visibility pass per keyframe: rough poses are off by
        decimetres, which changes little of what is seen) are scored two-way (``two_way_cost``: BIM edges
        -> segments and segments -> BIM edges). A candidate is kept only when it cuts the two-way edge
        cost to ``MIN_EDGE_GAIN`` of the rough translation's, does not raise the depth residual (truncated
        at ``DEPTH_TRUNCATE_M``), keeps half the matched BIM samples, has no rival fit within
        ``AMBIGUITY_RATIO`` of its cost elsewhere and moves the camera by at most ``max_move_m`` (default
        ``max_translation_change_m``); among those the lowest sum of the relative residuals wins. Without
        depth only the edges decide."""
        t0, c0 = time.perf_counter(), time.process_time()
        max_move_m = self.max_translation_change_m if max_move_m is None else max_move_m
        maps = line_maps(segs, key.assignment) if maps is None else maps
        samples = segment_samples(segs, key.assignment)
        pe = self.visible_edges(T) if pe is None else pe

        memo = {}

        def two_way(C):
            k = C.tobytes()
            if k not in memo:
                memo[k] = two_way_cost(maps, samples, self.edge_axes, pe, self.pin, C)
            return memo[k]

        def score(C):
            return two_way(C)[0]

        cands = {"rough": T}
        ambiguous = []
        edge_fit = align_edges(maps, self.edge_axes, pe, self.pin, T, score=score)
        rival_ratio = edge_fit.rival_cost / max(edge_fit.cost_after, 1e-9)
        if rival_ratio < AMBIGUITY_RATIO:
            ambiguous.append("edges")  # another translation explains the edges almost as well: stairs, tiles
        cands["edges"] = edge_fit.T_wc
        pts = None
        if depth is not None:
            pts = depth_points(depth, self.intr, depth_scale, step=12)
            cands.update(self._depth_candidates(depth, depth_scale, pts, T, maps, pe, score, res))
        scores = {}
        for name, C in cands.items():
            e, n = two_way(C)
            rms = depth_rms(self.scene, pts, C, DEPTH_TRUNCATE_M) if pts is not None else None
            scores[name] = {"edge_cost_px": e, "n_matched": n, "depth_rms_m": rms}
        base = scores["rough"]
        for name, C in cands.items():  # rough poses are off by decimetres: a metre means other structure
            scores[name]["moved_m"] = float(np.linalg.norm(C[:3, 3] - T[:3, 3]))
            scores[name]["t_m"] = C[:3, 3].tolist()
        best = _pick_candidate(scores, ambiguous, max_move_m, pts is not None)
        why = ", ".join(f"{n}: {sc['edge_cost_px']:.2f} px"
                        + (f" / {sc['depth_rms_m']:.4f} m" if pts is not None else "")
                        for n, sc in scores.items())
        if best != "rough" and scores[best]["moved_m"] > VERIFY_MOVE_M:
            # the camera moved far enough to see other things: the winner must also beat the rough pose
            # with the edges visible from where it puts the camera (a second visibility pass)
            C = cands[best]
            own = two_way_cost(maps, samples, self.edge_axes, self.visible_edges(C), self.pin, C)[0]
            scores[best]["edge_cost_own_visibility_px"] = own
            if own >= base["edge_cost_px"]:
                why += (f"; {best} rejected: {own:.2f} px with the edges visible from its own pose, "
                        f"not below the rough {base['edge_cost_px']:.2f} px")
                best = "rough"
        if ambiguous:
            why += f"; edge fit ambiguous (a translation {rival_ratio:.2f}x as costly lies elsewhere)"
        res.stages["translation"] = {"accepted": best != "rough", "chosen": best, "candidates": scores,
                                     "edge_rival_ratio": rival_ratio if np.isfinite(rival_ratio) else None,
                                     "why": f"kept {best} ({why})"}
        res.ms["translation"] = 1e3 * (time.perf_counter() - t0)
        res.ms["translation_cpu"] = 1e3 * (time.process_time() - c0)
        return cands[best]

    def _depth_candidates(self, depth, depth_scale, pts, T, maps, pe, score, res) -> dict:
        """Translation candidates from the depth image: ICP of ``pts`` (camera frame) against the mesh,
        the edge fit started from it and the per-direction plane offsets (recorded in ``res``)."""
        fit = align_depth(self.scene, pts, T)
        planes = align_planes(self.scene, self.M, *depth_points_normals(depth, self.intr, depth_scale), T,
                              self.pin.scaled(0.25))
        res.stages["depth_planes"] = {"axes": planes.axes}
        from_icp = align_edges(maps, self.edge_axes, pe, self.pin, fit.T_wc, score=score).T_wc
        return {"depth_icp": fit.T_wc, "depth_icp+edges": from_icp, "depth_planes": planes.T_wc}


def _pick_candidate(scores: dict, ambiguous: list, max_move_m: float, with_depth: bool) -> str:
    """The translation candidate kept (see ``Refiner._translation``): among those that cut the two-way
    edge cost to ``MIN_EDGE_GAIN`` of the rough pose's, keep half its matched samples, are not ambiguous,
    move at most ``max_move_m`` and (with depth) do not raise the depth residual, the lowest sum of
    residuals relative to the rough pose's; "rough" when none qualifies."""
    base = scores["rough"]
    best, best_score = "rough", 2.0 if with_depth else 1.0
    for name, sc in scores.items():
        worse_edges = (sc["edge_cost_px"] > MIN_EDGE_GAIN * base["edge_cost_px"]
                       or sc["n_matched"] < 0.5 * base["n_matched"])
        if name == "rough" or worse_edges or name in ambiguous or sc["moved_m"] > max_move_m:
            continue
        total = sc["edge_cost_px"] / max(base["edge_cost_px"], 1e-9)
        if with_depth:
            if sc["depth_rms_m"] > base["depth_rms_m"]:
                continue
            total += sc["depth_rms_m"] / max(base["depth_rms_m"], 1e-9)
        if total < best_score:
            best, best_score = name, total
    return best
