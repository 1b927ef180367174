"""One BLAS thread inside the engine's per-scan and per-keyframe work, the caller's setting outside it."""

import numpy as np
import pytest

from bimloc_addon.threads import one_blas_thread, with_one_blas_thread

threadpoolctl = pytest.importorskip("threadpoolctl")


def _blas_threads() -> list[int]:
    return [p["num_threads"] for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas"]


def test_blas_runs_on_one_thread_inside_and_as_before_outside():
    with threadpoolctl.threadpool_limits(2, user_api="blas"):  # as on a 2-core machine, whatever this one has
        before = _blas_threads()
        if not before or max(before) < 2:
            pytest.skip("BLAS runs one thread here whatever is asked")

        @with_one_blas_thread
        def inside():
            np.linalg.inv(np.eye(6) * 2.0)
            return _blas_threads()

        assert inside() == [1] * len(before)
        with one_blas_thread():
            assert _blas_threads() == [1] * len(before)
        assert _blas_threads() == before
