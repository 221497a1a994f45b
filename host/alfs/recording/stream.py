"""``alfs stream --record FILE``: the sensor stream recorded in the session recording format.

:class:`RecordedLink` wraps an ``alfs.link.SensorLink``: everything that reads frames from the link (the re-tare
of ``--calibration`` and the stream view alike) reads through it, so every frame the host received is recorded,
with its arrival time and device time. It also records the link's events (opened, lost, back, gave up, version
error), each outage when it ends, the link and decoder counters about once a second, and, with a calibration,
the forces in N (the newest counts of both chips through the record, the chip of the new sample holding the
other's last value). Everything else is the link's own (attributes are forwarded).
"""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from alfs.recording.link_events import LinkEventTap
from alfs.recording.schema import RecordingLayout
from alfs.recording.writer import SessionRecorder

log = logging.getLogger(__name__)


class RecordedLink:
    """A SensorLink whose every received frame, event and outage goes to a :class:`SessionRecorder`.

    Parameters
    ----------
    link : alfs.link.SensorLink
    path : str or Path
        The recording (refused if it exists).
    calibration : str or Path, optional
        The calibration record file used (stored as an attribute).
    command : str
        What was run (an attribute).
    clock : callable
    counters_interval_s : float
    """

    def __init__(self, link, path, calibration=None, command: str = "alfs stream", clock=time.monotonic,
                 counters_interval_s: float = 1.0, recorder_kw: dict | None = None):
        self._link = link
        self._clock = clock
        self.counters_interval_s = float(counters_interval_s)
        self.recorder = SessionRecorder(path, RecordingLayout(),
                                        calibration=Path(calibration) if calibration else None,
                                        attrs={"command": command, "port": str(getattr(link, "port", "")),
                                               "baudrate": int(getattr(link, "baudrate", 0) or 0)},
                                        **(recorder_kw or {}))
        self._converter = None
        self._last_counts = [None, None]
        self._tap = LinkEventTap(link, self.recorder, counters_interval_s)
        self.frames = 0

    def __getattr__(self, name):
        return getattr(self._link, name)

    # -- lifecycle ------------------------------------------------------------------------------------------
    def open(self):
        """Open the port, then create the recording. An existing file is refused first, and a port that does
        not open leaves no file behind; nothing is lost in between (frames wait in the link's queue until read,
        and every read is recorded)."""
        path = self.recorder.path
        if path.exists():
            from alfs.errors import RecorderError
            raise RecorderError(f"recording {path} already exists: choose another file name (a recording is "
                                f"never overwritten)")
        self._link.open()
        try:
            self.recorder.open()
        except Exception:
            self._link.close()
            raise
        self.recorder.link_event("open", f"{self._link.port} at {self._link.baudrate} baud")
        return self

    def close(self, error: BaseException | None = None):
        """Close the link, then the recording (the ongoing outage and the final counters recorded)."""
        self._link.close()
        now = self._clock()
        self._tap.close(now)                                  # an outage still going on: its end is NaN
        if error is not None:
            self.recorder.link_event("ended", f"{type(error).__name__}: {error}", now)
        return self.recorder.close()

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close(exc[1])

    # -- what the link delivers -----------------------------------------------------------------------------
    def calibrated(self, record) -> None:
        """From now on, record forces converted with ``record`` (the re-tared calibration record)."""
        self._converter = record
        offset = getattr(record, "offset_counts", None)
        self.recorder.event("info", "calibration_offset",
                            json.dumps({"offset_counts": [float(v) for v in offset]} if offset is not None else {}),
                            source="calibration")

    def read(self, timeout_s=None):
        """The link's ``read``, recording what it returns (and the events it raises)."""
        try:
            rx = self._link.read(timeout_s)
        except Exception as exc:
            kind = "version_error" if "protocol" in type(exc).__name__.lower() else "gave_up"
            self.recorder.link_event(kind, str(exc))
            raise
        now = self._clock()
        if rx is not None:
            self.frames += 1
            self.recorder.sensor_frame(rx)
            self._forces(rx)
        self._tap.poll(now)
        return rx

    def __iter__(self):
        while True:
            item = self.read(0.1)
            if item is not None:
                yield item
            elif getattr(self._link, "_thread", None) is None:
                return

    def _forces(self, rx):
        f = rx.frame
        chip = getattr(f, "chip", None)
        if chip not in (0, 1) or getattr(f, "timeout", True):
            return
        self._last_counts[chip] = f.value
        if self._converter is None or None in self._last_counts:
            return
        tn, rn = self._converter.counts_to_force_n(self._last_counts[0], self._last_counts[1])
        self.recorder.append("forces/samples", t_host_s=rx.t_host_s if rx.t_host_s is not None else rx.rx_host_s,
                             chip=chip, seq=f.seq, tangential_n=float(tn), radial_n=float(rn))
