"""One keyframe's pose correction: the rough and refined poses, each stage's verdict, timings and the
keyframe/BIM agreement before and after (``refine.Refiner`` and ``seed.seed_refine`` both return it)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .segments import Segments


@dataclass
class FrameResult:
    timestamp: float
    T_rough: np.ndarray
    T_refined: np.ndarray
    flagged: bool = False
    partial: bool = False  # only the one supported direction was aligned (two rotation DOF)
    reason: str | None = None
    stages: dict = field(default_factory=dict)  # stage -> {"accepted": bool, "why": str, ...}
    ms: dict = field(default_factory=dict)  # stage -> wall ms; "<stage>_cpu" -> this process's CPU ms
    agreement_before: dict = field(default_factory=dict)
    agreement_after: dict = field(default_factory=dict)
    n_segments: int = 0
    steps: int = 0  # correction steps (seed)
    segments: Segments | None = None  # the keyframe's segments and their VP axis (-1 none), for overlays
    assignment: np.ndarray | None = None

    def report(self) -> dict:
        b, a = self.agreement_before, self.agreement_after
        return {"timestamp": self.timestamp, "flagged": self.flagged, "partial": self.partial,
                "reason": self.reason,
                "vps_keyframe": b.get("vps_keyframe"), "vps_before": b.get("vps_bim"),
                "vps_after": a.get("vps_bim"),
                "delta_d_px_before": b.get("delta_d_px"), "delta_d_px_after": a.get("delta_d_px"),
                "delta_vp_deg_before": b.get("delta_vp_deg"), "delta_vp_deg_after": a.get("delta_vp_deg"),
                "delta_theta_deg_before": b.get("delta_theta_deg"),
                "delta_theta_deg_after": a.get("delta_theta_deg"),
                "n_segments": self.n_segments, "stages": self.stages, "steps": self.steps,
                "ms": {k: round(v, 2) for k, v in self.ms.items() if not k.endswith("_cpu")},
                "cpu_ms": {k[:-4]: round(v, 2) for k, v in self.ms.items() if k.endswith("_cpu")},
                "pose_rough": self.T_rough.tolist(), "pose_refined": self.T_refined.tolist()}
