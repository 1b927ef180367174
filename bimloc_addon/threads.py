"""Native thread pools around the engine's per-scan and per-keyframe work.

Tracking a scan and refining a keyframe do many small linear-algebra calls (6x6 solves, (N, 3) @ (3, 3)
products). OpenBLAS spreads each over its threads, and waking and spinning them costs more than the work:
with one BLAS thread the office walk's tracking takes 19.8 instead of 31.1 ms CPU per scan at idle
(bench lidar_threads; wall 14.8 vs 15.6 ms) and a walk keyframe's refinement 48 instead of 62 ms CPU at
load 3 (2 cores). open3d, OpenCV and ifcopenshell keep their own threads.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable
from typing import TypeVar

F = TypeVar("F", bound=Callable)


@functools.cache
def _controller():
    """threadpoolctl's view of the BLAS libraries loaded now (numpy's among them); None without it."""
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:
        return None
    return ThreadpoolController()


def one_blas_thread():
    """Context in which BLAS runs on one thread (a no-op when threadpoolctl is missing)."""
    controller = _controller()
    return contextlib.nullcontext() if controller is None else controller.limit(limits=1, user_api="blas")


def with_one_blas_thread(fn: F) -> F:
    """Decorator: ``fn`` runs inside ``one_blas_thread()``."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with one_blas_thread():
            return fn(*args, **kwargs)
    return wrapper
