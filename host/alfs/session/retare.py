"""A re-tare during a running session (the operator's key `r`).

The start-up re-tare (`alfs.calibration.session.retare`, as ``alfs stream --calibration``) can find the
unloaded offset moved beyond the record's ``max_offset_drift_n``: a hand resting on the pushrim at start,
or a loosened mount. A stimulating session must not run on forces that may be off by that much, so arming is
refused (`LiveSession.arm`) until a re-tare within the limit succeeds; this is that re-tare, done while the
session runs and records.

The session loop owns the link, so it hands every frame it reads to `FrameFeed` while a re-tare is in
progress; a worker thread runs the same measurement as at start-up (`retare`: a stable window of the
record's stability criterion, judged against the calibration record's own offset and drift limit) on
those frames. The result goes back to the loop, which applies the new offset at a frame boundary and
records it (table ``session/retares``; `alfs replay` applies it at the same frame).
"""
from __future__ import annotations

import logging
import queue
import threading
import time

log = logging.getLogger(__name__)


class FrameFeed:
    """What `alfs.calibration.source.LinkReadingSource` reads: the frames the loop received (``read`` as a
    SensorLink's). The loop thread `put`s, the worker reads."""

    def __init__(self):
        self._q: queue.Queue = queue.Queue()

    def put(self, rx) -> None:
        self._q.put(rx)

    def read(self, timeout_s=None):
        try:
            if timeout_s:
                return self._q.get(timeout=timeout_s)
            return self._q.get_nowait()
        except queue.Empty:
            return None


class SessionRetare:
    """One re-tare during a session (module docstring).

    Parameters
    ----------
    record : CalibrationRecord
        The calibration record as loaded from its file: its offset and drift limit are the reference.
    on_done : callable(result, error)
        Called from the worker thread with the `RetareResult` (error None) or (None, the error's text).
    clock : callable
    """

    def __init__(self, record, on_done, clock=time.monotonic):
        self.record = record
        self.on_done = on_done
        self.clock = clock
        self.feed = FrameFeed()
        self._thread: threading.Thread | None = None

    def start(self) -> "SessionRetare":
        self._thread = threading.Thread(target=self._run, name="session-retare", daemon=True)
        self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self):
        from alfs.calibration.session import retare
        from alfs.calibration.source import LinkReadingSource
        try:
            res = retare(self.record, LinkReadingSource(self.feed), clock=self.clock)
        except Exception as exc:   # unstable (a push), saturated, a dead channel: the message says which
            log.info("re-tare during the session failed: %s", exc)
            self.on_done(None, f"{exc}")
            return
        self.on_done(res, None)
