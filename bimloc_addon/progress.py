"""Progress reporting and cancellation for long engine work.

Engine functions take ``progress(done, total, message)`` and ``cancelled() -> bool`` callables; the
Blender layer maps them to the window-manager progress and status text, the CLI to a progress line.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

from .errors import Cancelled

ProgressFn = Callable[[int, int, str], None]
CancelFn = Callable[[], bool]


def no_progress(done: int, total: int, message: str = "") -> None:
    """Progress sink that ignores everything."""


def never_cancelled() -> bool:
    return False


def check_cancel(cancelled: CancelFn | None) -> None:
    """Raise Cancelled when the cancel check says so."""
    if cancelled is not None and cancelled():
        raise Cancelled("cancelled by the user")


class ProgressLine:
    """A single self-updating progress line on stderr (at most ~10 updates per second)."""

    def __init__(self, stream=None, min_interval_s: float = 0.1):
        self.stream = stream or sys.stderr
        self.min_interval_s = min_interval_s
        self._last = 0.0
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def __call__(self, done: int, total: int, message: str = "") -> None:
        now = time.monotonic()
        final = total > 0 and done >= total
        if not final and now - self._last < self.min_interval_s:
            return
        self._last = now
        pct = f"{100.0 * done / total:5.1f}%" if total else "     "
        text = f"[{done}/{total}] {pct} {message}"
        if self._tty:
            self.stream.write("\r" + text[:120].ljust(120) + ("\n" if final else ""))
        elif final or now - getattr(self, "_last_plain", 0.0) > 2.0:
            self._last_plain = now
            self.stream.write(text + "\n")
        self.stream.flush()
