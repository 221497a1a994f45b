"""A transparent tap between the governor and the stimulator driver: it logs every write and its ack.

The governor (alfs.stim.governor) keeps only the latest acknowledgement (`Governor.last_ack`); a session
that must account for *every* command (the demo's "nothing was lost", the latency benchmark) needs each
write: when the writer thread handed it to the driver, when the driver returned the device's ack, and what
was acknowledged. `AckTap` is a `Stimulator` that delegates everything to the real driver and appends one
`WriteRecord` per `_write` to a thread-safe deque the loop drains. It adds no public method that can send a
non-zero intensity (the interface's safety contract): it only forwards.
"""
from __future__ import annotations

import collections
import time
from dataclasses import dataclass
from typing import Sequence

from alfs.stim.stimulator import Setpoint, Stimulator, StimulatorStatus, WriteAck


@dataclass(frozen=True)
class WriteRecord:
    """One `_write`: host times when it started (the bytes go to the port) and returned, the ack or the error."""

    t_start_s: float
    t_end_s: float
    setpoints: tuple
    ack: WriteAck | None
    error: str = ""


class AckTap(Stimulator):
    """Delegates to `inner`; logs each write (module docstring)."""

    SAFE_PUBLIC = ("drain",)          # a read-out of the log (the interface contract's list)

    def __init__(self, inner: Stimulator, clock=time.monotonic):
        super().__init__()
        self.inner = inner
        self.limits = inner.limits
        self.max_write_s = getattr(inner, "max_write_s", Stimulator.max_write_s)
        self.hold_s = getattr(inner, "hold_s", 0.0)
        self._clock = clock
        self.writes: collections.deque = collections.deque()
        self.n_writes = 0

    def open(self, frequency_hz: float, channels: Sequence[int], timeout_s: float = 2.0) -> None:
        self.inner.open(frequency_hz, channels, timeout_s)

    def stop(self) -> None:
        self.inner.stop()

    def status(self) -> StimulatorStatus:
        return self.inner.status()

    def close(self) -> None:
        self.inner.close()

    def _reenable(self, frequency_hz: float, channels: Sequence[int], timeout_s: float = 2.0) -> None:
        self.inner._reenable(frequency_hz, channels, timeout_s)

    def _simulated_reason(self) -> str:
        from alfs.stim.governor import simulated_device_reason
        return simulated_device_reason(self.inner)

    def set_fault_callback(self, callback) -> None:
        super().set_fault_callback(callback)
        self.inner.set_fault_callback(callback)

    def _write(self, setpoints: Sequence[Setpoint]) -> WriteAck:
        t0 = self._clock()
        try:
            ack = self.inner._write(setpoints)
        except Exception as exc:
            self.writes.append(WriteRecord(t0, self._clock(), tuple(setpoints), None, f"{type(exc).__name__}: {exc}"))
            self.n_writes += 1
            raise
        self.writes.append(WriteRecord(t0, self._clock(), tuple(setpoints), ack))
        self.n_writes += 1
        return ack

    def drain(self) -> list[WriteRecord]:
        """The writes logged since the last drain (any thread)."""
        out = []
        while True:
            try:
                out.append(self.writes.popleft())
            except IndexError:
                return out
