"""`sim`: the in-process simulated stimulator (spec ``sim``), for the governor's tests, the demo and replay.

It behaves like a device that applies each update at once and confirms it: every received setpoint
list is logged with the time of the injected clock (`received`), and `output_at` answers "what was
the device putting out at time t". It checks what it receives against its own limits independently of
the governor (a setpoint outside them is refused with `StimulatorNackError`, as a real device would),
and honours the sticky stop of the interface contract.

Fault injection (for tests; nothing here can make it stimulate): `fail_next` makes the next `_write`
raise a given error, `block_writes` makes `_write` wait on an event after applying the update (a
device that is slow to acknowledge, as pysciencemode waits for RehaStim2's ack), `report_fault`
makes the device report a fault through the fault callback.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

from alfs.errors import ConfigError, StimulatorError, StimulatorNackError, StimulatorStoppedError
from alfs.stim.stimulator import DeviceLimits, Setpoint, Stimulator, StimulatorStatus, WriteAck, register

log = logging.getLogger(__name__)

SIM_LIMITS = DeviceLimits(name="simulated stimulator", n_channels=8, current_ma=(0.0, 130.0),
                          pulse_width_us=(20.0, 500.0), frequency_hz=(1.0, 100.0), current_step_ma=1.0,
                          pulse_width_step_us=1.0)
"""RehaStim2's ranges (ScienceMode2 description, Table 1), up to 100 Hz."""


@dataclass(frozen=True)
class Received:
    """One thing the simulated device received: ``what`` is "open", "write", "stop" or "close"."""

    t_s: float
    what: str
    setpoints: tuple[Setpoint, ...]
    stopped: bool

    @property
    def max_current_ma(self) -> float:
        return max((s.current_ma for s in self.setpoints), default=0.0)


class SimStimulator(Stimulator):
    """In-process simulated stimulator; `clock` is the time source of its log (injectable)."""

    limits = SIM_LIMITS
    SAFE_PUBLIC = ("fail_next", "block_writes", "report_fault", "output_at", "received", "writes_in_progress",
                   "frequency_hz")

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        super().__init__()
        self._clock = clock
        self._lock = threading.Lock()
        self.received: list[Received] = []
        self._open = False
        self._stopped = True
        self._channels: tuple[int, ...] = ()
        self._output: tuple[Setpoint, ...] = ()
        self._last_ack_s: float | None = None
        self._fault: str | None = None
        self._fail_next: StimulatorError | None = None
        self._block: threading.Event | None = None
        self.writes_in_progress = 0
        self.frequency_hz: float | None = None

    # -- public, always safe -------------------------------------------------------------------------
    def open(self, frequency_hz: float, channels: Sequence[int], timeout_s: float = 2.0) -> None:
        lo, hi = self.limits.frequency_hz
        if not lo <= frequency_hz <= hi:
            raise ConfigError(f"sim stimulator: frequency {frequency_hz} Hz outside {lo}-{hi} Hz")
        chans = tuple(sorted(int(c) for c in channels))
        if not chans or len(set(chans)) != len(chans) or not all(1 <= c <= self.limits.n_channels for c in chans):
            raise ConfigError(f"sim stimulator: channels {list(channels)}: expected distinct channels "
                              f"1-{self.limits.n_channels}")
        with self._lock:
            self._open, self._stopped, self._channels = True, False, chans
            self.frequency_hz = float(frequency_hz)
            self._fault = None
            self._output = tuple(Setpoint(c, 0.0, self.limits.pulse_width_us[0]) for c in chans)
            self.received.append(Received(self._clock(), "open", self._output, False))

    def stop(self) -> None:
        with self._lock:
            self._stopped = True
            self._output = tuple(Setpoint(s.channel, 0.0, s.pulse_width_us) for s in self._output)
            self.received.append(Received(self._clock(), "stop", self._output, True))
        if self._block is not None:
            pass  # a blocked _write stays blocked: stop() never waits for it (interface contract)

    def status(self) -> StimulatorStatus:
        with self._lock:
            return StimulatorStatus(open=self._open, stimulating=any(s.current_ma > 0 for s in self._output),
                                    last_ack_host_s=self._last_ack_s, fault=self._fault)

    def close(self) -> None:
        self.stop()
        with self._lock:
            if self._open:
                self.received.append(Received(self._clock(), "close", self._output, True))
            self._open = False

    # -- test knobs -------------------------------------------------------------------------------------
    def fail_next(self, error: StimulatorError) -> None:
        """The next `_write` raises `error` (before applying anything)."""
        self._fail_next = error

    def block_writes(self, event: threading.Event | None) -> None:
        """`_write` applies its update, then waits until `event` is set before returning (None: don't)."""
        self._block = event

    def report_fault(self, message: str, kind: str | None = "stimulator_error") -> None:
        """The device reports a fault (as RehaStim2's StimulationError or a CANopen EMCY) and stops."""
        with self._lock:
            self._fault = message
            self._stopped = True
            self._output = tuple(Setpoint(s.channel, 0.0, s.pulse_width_us) for s in self._output)
            self.received.append(Received(self._clock(), "stop", self._output, True))
        self._report_fault(message, kind)

    # -- what the device did ------------------------------------------------------------------------------
    def output_at(self, t_s: float) -> tuple[Setpoint, ...]:
        """The setpoints the device was putting out at time `t_s` (after everything received at or before it)."""
        out: tuple[Setpoint, ...] = ()
        for r in self.received:
            if r.t_s > t_s:
                break
            out = r.setpoints
        return out

    def _reenable(self, frequency_hz: float, channels: Sequence[int], timeout_s: float = 2.0) -> None:
        """`open()` re-initialises the channels of an open device (no reconnection)."""
        self.open(frequency_hz, channels, timeout_s)

    # -- the governor's road ------------------------------------------------------------------------------
    def _write(self, setpoints: Sequence[Setpoint]) -> WriteAck:
        err, self._fail_next = self._fail_next, None
        if err is not None:
            raise err
        sp = tuple(setpoints)
        with self._lock:
            if not self._open:
                raise StimulatorError("sim stimulator: not open")
            if tuple(s.channel for s in sp) != self._channels:
                raise StimulatorNackError(f"sim stimulator: update for channels {[s.channel for s in sp]}, "
                                          f"configured {list(self._channels)}")
            i_lo, i_hi = self.limits.current_ma
            w_lo, w_hi = self.limits.pulse_width_us
            for s in sp:
                if not (math.isfinite(s.current_ma) and i_lo <= s.current_ma <= i_hi
                        and math.isfinite(s.pulse_width_us) and w_lo <= s.pulse_width_us <= w_hi):
                    raise StimulatorNackError(f"sim stimulator: channel {s.channel}: {s.current_ma} mA / "
                                              f"{s.pulse_width_us} us outside {i_lo}-{i_hi} mA, {w_lo}-{w_hi} us")
            if self._stopped and any(s.current_ma > 0 for s in sp):
                raise StimulatorStoppedError("sim stimulator: stopped; open it again before stimulating")
            self._output = sp
            t = self._clock()
            self.received.append(Received(t, "write", sp, self._stopped))
            self.writes_in_progress += 1
        try:
            block = self._block
            if block is not None:
                block.wait()
        finally:
            with self._lock:
                self.writes_in_progress -= 1
                self._last_ack_s = self._clock()
        return WriteAck(self._last_ack_s, sp)


def _factory(rest: str) -> SimStimulator:
    if rest:
        raise ConfigError(f"--stimulator 'sim:{rest}': the simulated stimulator takes no options (use 'sim')")
    return SimStimulator()


register("sim", _factory)
