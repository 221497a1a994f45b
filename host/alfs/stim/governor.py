"""The safety governor: the one road from "the controller wants these activations" to a stimulator.

`Governor` owns the driver (nobody else holds it) and is the only caller of its `_write`. Per command it
maps activations to intensities (`alfs.stim.mapping`), then clamps each channel to its cap (the lower
of the profile's maximum comfortable intensity, its charge ceiling and the device's limit), to the start
ramp and to the slew limit, and quantises to the device's step, always towards the previous value so
that neither the cap nor the slew limit can be crossed by rounding. Every clamp is reported with its
reason in the returned `GovernedCommand` (and logged: episodes at INFO, each clamp at level 5).

Threads (docs/stimulation.md, "Threads"):

- the caller's thread (the session's loop, ~80-95 calls/s): `command()` does arithmetic only and hands
  the governed setpoints to the writer through a one-slot mailbox (the newest replaces an unsent one);
  it never waits for a device;
- the writer thread: the only one that calls the driver's `_write`, which may block until the device
  acknowledges (pysciencemode waits for RehaStim2's ack);
- the watchdog thread: every `check_s` (10 ms for the default 100 ms) it zeroes and stops the device if no
  command came for ``watchdog_s`` (it fires once ``watchdog_s - check_s - stop_margin_s`` has passed:
  on-time checks fire by ``watchdog_s - stop_margin_s``, which leaves ``stop_margin_s`` = 10 ms for the
  thread waking late and the stop's way to the device: the zero is out at the device before ``watchdog_s``;
  with a 20 ms period and no margin the fault campaign measured a zero 100.3 ms after a stalled loop's last
  command), or if a `_write` has been blocked longer than ``write_timeout_s``.

Zeroing never goes through the writer: `fault`, `disarm`, `pause` and the watchdog call the driver's
`stop()` directly, which the interface contract requires to work while `_write` is blocked in another
thread and to refuse any non-zero `_write` afterwards until the driver is opened again.

States: CLOSED -> open() -> DISARMED -> arm(reason) -> ARMED <-> pause()/resume() PAUSED; any fault ->
FAULT (latched: everything zero, device stopped) until the operator re-arms with a reason. The
governor starts disarmed. Process exit by any path leaves the stimulator stopped: context manager,
atexit (and threading's pre-join exit hook, which runs before non-daemon threads such as
pysciencemode's are waited for), handlers for the signals that end a process (SIGINT, SIGTERM, SIGHUP:
the terminal closed or the ssh link dropped, SIGQUIT: Ctrl-\\) and an uncaught-exception hook; kill -9 is
left to the device's own watchdog (RehaStim2: 1.2 s, docs/stimulation.md). SIGTSTP (Ctrl-Z) stops a
process without ending it, which would leave the device on its last setpoint until its own watchdog: the
handler zeroes first (a `signal` fault, latched: after `fg` the operator re-arms) and then suspends the
process as the default action would. The handlers chain to the ones installed before them.
"""
from __future__ import annotations

import atexit
import logging
import math
import os
import signal
import stat
import sys
import threading
import time
import weakref
from collections import deque
from dataclasses import dataclass
from enum import Enum
from typing import Callable, Mapping, Sequence

from alfs.errors import (ConfigError, StimulatorCorruptError, StimulatorError, StimulatorNackError,
                         StimulatorPortError, StimulatorSilentError, StimulatorStoppedError)
from alfs.model.parameters import MUSCLE_NAMES
from alfs.stim.faults import Fault, FaultKind
from alfs.stim.mapping import map_unchecked
from alfs.stim.profile import Profile
from alfs.stim.stimulator import Setpoint, Stimulator, WriteAck

log = logging.getLogger(__name__)
TRACE = 5
"""Log level of the per-command clamp records (below DEBUG: one per channel per tick)."""

MAX_WATCHDOG_S = 0.25
"""The watchdog may be configured shorter, never longer (issue 9)."""
DEFAULT_WRITE_TIMEOUT_S = 0.25
"""A `_write` blocked longer than this is a silent stimulator (drivers time out earlier themselves)."""
_EPS = 1e-9


class GovernorState(Enum):
    closed = "closed"
    disarmed = "disarmed"
    armed = "armed"
    paused = "paused"
    fault = "fault"


@dataclass(frozen=True)
class Clamp:
    """One channel's value was limited: `reason` is max_comfortable, charge, device, ramp, slew or
    below_device_min; values in the profile's unit (mA or µs)."""

    channel: int
    reason: str
    requested: float
    governed: float


@dataclass(frozen=True)
class GovernedCommand:
    """What one `command()` decided. Per-channel tuples follow ``channels`` (the profile's order)."""

    seq: int
    t_s: float                              # the caller's time of the inputs
    t_gov_s: float                          # the governor's clock when it decided
    state: GovernorState
    channels: tuple[int, ...]
    activation: tuple[float | None, ...]    # None when commanded by intensity
    requested: tuple[float, ...]            # mapped intensity before any clamp (mA or µs)
    governed: tuple[Setpoint, ...]          # what goes to the device
    clamps: tuple[Clamp, ...]
    acknowledged: WriteAck | None           # the device's latest confirmation known now
    fault: Fault | None = None              # the fault this command raised, if any

    @property
    def governed_values(self) -> tuple[float, ...]:
        return tuple(s.current_ma for s in self.governed)


@dataclass(frozen=True)
class GovernorEvent:
    """For the recorder's ``events/``: arm, disarm, pause, resume, fault, open, close, clamp_start, clamp_end."""

    t_s: float
    kind: str
    detail: str


#: Time the watchdog leaves before ``watchdog_s`` for its own thread waking late (a few ms on a loaded
#: 2-core machine) and for the stop to reach the device (a RehaStim2 stop: one packet at 460800 baud, < 1 ms
#: on the line + USB-serial latency; a CANopen RPDO ~0.3 ms at 500 kbit/s).
STOP_MARGIN_S = 0.01

_ERROR_KINDS: tuple[tuple[type, FaultKind], ...] = (
    (StimulatorNackError, FaultKind.stimulator_nack),
    (StimulatorSilentError, FaultKind.stimulator_silent),
    (StimulatorCorruptError, FaultKind.stimulator_corrupt),
    (StimulatorPortError, FaultKind.port_gone),
)


def effective_caps(profile: Profile, limits) -> dict[int, tuple[float, str]]:
    """Per channel: the cap the governor enforces, in the profile's unit (mA, or µs with pulse-width
    modulation), and what sets it: the lowest of the maximum comfortable intensity, the charge ceiling
    (`max_charge_uc` / the fixed quantity) and the device's limit, quantised down to the device's step.
    The governor's own caps; summaries and reports use it too (what the person could have received)."""
    mod = profile.modulation
    if mod == "current":
        step, device_max = float(limits.current_step_ma), float(limits.current_ma[1])
    else:
        step, device_max = float(limits.pulse_width_step_us), float(limits.pulse_width_us[1])
    out = {}
    for c in profile.channels:
        options = [(c.range_(mod)[1], "max_comfortable"), (device_max, "device")]
        q = c.charge_cap(mod)
        if q is not None:
            options.append((q, "charge"))
        cap, why = min(options, key=lambda o: o[0])
        out[c.channel] = (math.floor(cap / step + _EPS) * step, why)
    return out


#: Linux device numbers of pseudo-terminal slaves (/dev/pts/N: majors 136-143, the kernel's
#: Documentation/admin-guide/devices.txt). The simulated devices (alfs.sim) sit on ptys; a real stimulator's
#: USB-serial adapter is a ttyUSB/ttyACM device. A real device behind a pty bridge (socat, ser2net) would be
#: taken as simulated: the guard is against a mistake, not against a determined operator.
PTY_SLAVE_MAJORS = range(136, 144)


def pseudo_terminal_reason(port: str) -> str:
    """'PORT is a pseudo-terminal ...' if `port` (after symlinks) is a pty slave, else ''."""
    try:
        st = os.stat(port)
    except (OSError, ValueError, TypeError):
        return ""
    if stat.S_ISCHR(st.st_mode) and os.major(st.st_rdev) in PTY_SLAVE_MAJORS:
        real = os.path.realpath(port)
        return f"{port}{f' ({real})' if real != port else ''} is a pseudo-terminal, as the simulated devices use"
    return ""


def simulated_device_reason(stimulator) -> str:
    """Why `stimulator`'s device is certainly a simulated one, or '' if it may be a real stimulator.

    Read from the driver's public description, without a method of the Stimulator interface: the in-process
    `alfs.stim.sim.SimStimulator`; CANopen on python-can's virtual bus; a RehaStim2 or a CANopen adapter whose
    port is a pseudo-terminal (`pseudo_terminal_reason`). A wrapper (the session's tap, replay's stand-in)
    answers for itself with a ``_simulated_reason()`` method. Anything else (a USB-serial port, an unknown
    driver) may be real."""
    hook = getattr(stimulator, "_simulated_reason", None)
    if callable(hook):
        return str(hook() or "")
    from alfs.stim.sim import SimStimulator
    if isinstance(stimulator, SimStimulator):
        return "the in-process simulated stimulator"
    spec = getattr(stimulator, "spec", None)
    if getattr(spec, "interface", None) == "virtual":
        return f"python-can's in-process virtual bus (channel {getattr(spec, 'channel', '')!r})"
    port = getattr(stimulator, "port_name", None) or getattr(spec, "channel", None)
    if isinstance(port, str) and port:
        return pseudo_terminal_reason(port)
    return ""


def fault_kind_for(exc: BaseException) -> FaultKind:
    """The fault kind a driver exception stands for."""
    for cls, kind in _ERROR_KINDS:
        if isinstance(exc, cls):
            return kind
    if isinstance(exc, StimulatorError):
        return FaultKind.stimulator_error
    return FaultKind.exception


class Governor:
    """The safety governor (module docstring). Use as a context manager, or `open()` ... `close()`.

    Parameters
    ----------
    profile : Profile
        The person's profile; checked against ``stimulator.limits`` here (ConfigError naming the field).
    stimulator : Stimulator
        An unopened driver; the governor owns it from now on.
    watchdog_s : float
        Longest time without a command before everything is zeroed and stopped; (0, 0.25] s.
    clock : callable
        Monotonic time source in s (injected for tests). All limits use this clock, never the caller's
        ``t_s``.
    write_timeout_s : float, optional
        A device write blocked longer than this is a `stimulator_silent` fault (default: the driver's
        ``max_write_s`` + 50 ms, at least 250 ms).
    open_timeout_s : float
        Passed to the driver's `open` (the device must answer within it).
    install_exit_handlers : bool
        atexit + signal handlers (SIGINT, SIGTERM, SIGHUP, SIGQUIT, SIGTSTP) + uncaught-exception hooks
        (default True; tests of the logic may turn them off).
    simulated_profile_override : str, optional
        A profile marked ``simulated = true`` (a simulated participant's numbers, measured on nobody) is
        refused on a stimulator that may be real (`simulated_device_reason` is empty: a RehaStim2 on a
        USB-serial port, CANopen over a real adapter), unless this gives the operator's reason; the reason is
        in the ``open`` event (recorded by the session).
    threads : bool
        Start the writer and watchdog threads (default True). False is for deterministic tests, which
        then call `_service_writer()` and `_service_watchdog()` themselves.
    on_event : callable, optional
        Called with each `GovernorEvent` (from the thread where it happened); must not block.
    on_ack : callable, optional
        Called from the writer thread with each `WriteAck` (what the device confirmed, for the
        recorder's ``stim/acknowledged``); must not block.
    """

    def __init__(self, profile: Profile, stimulator: Stimulator, *, watchdog_s: float = 0.1,
                 clock: Callable[[], float] = time.monotonic, write_timeout_s: float | None = None,
                 open_timeout_s: float = 5.0, install_exit_handlers: bool = True, threads: bool = True,
                 on_event: Callable[[GovernorEvent], None] | None = None,
                 on_ack: Callable[[WriteAck], None] | None = None,
                 simulated_profile_override: str | None = None):
        if not isinstance(stimulator, Stimulator):
            raise ConfigError(f"the governor needs a Stimulator driver, got {type(stimulator).__name__}")
        self.simulated_device = simulated_device_reason(stimulator)
        self.simulated_profile_override = (simulated_profile_override or "").strip()
        if not (isinstance(watchdog_s, (int, float)) and math.isfinite(watchdog_s)
                and 0.0 < watchdog_s <= MAX_WATCHDOG_S):
            raise ConfigError(f"watchdog_s = {watchdog_s!r}: expected a time in s, > 0 and <= {MAX_WATCHDOG_S}")
        if write_timeout_s is None:
            write_timeout_s = max(DEFAULT_WRITE_TIMEOUT_S, float(getattr(stimulator, "max_write_s", 0.2)) + 0.05)
        if not (math.isfinite(write_timeout_s) and write_timeout_s > 0):
            raise ConfigError(f"write_timeout_s = {write_timeout_s!r}: expected a positive time in s")
        limits = stimulator.limits
        profile.check_device(limits)
        self.profile = profile
        self._driver = stimulator
        self.limits = limits
        self.watchdog_s = float(watchdog_s)
        self.check_s = min(0.01, self.watchdog_s / 10.0)
        self.stop_margin_s = min(STOP_MARGIN_S, self.watchdog_s / 10.0)
        self.write_timeout_s = float(write_timeout_s)
        self.open_timeout_s = float(open_timeout_s)
        self._clock = clock
        self._install = install_exit_handlers
        self._threads_enabled = threads
        self._on_event = on_event
        self._on_ack = on_ack
        self.writes = 0
        """Setpoint lists the device confirmed since open."""
        self.writes_held = 0
        """Commands not written because the device already holds them (`Stimulator.hold_s`)."""
        self._hold_s = max(0.0, float(getattr(stimulator, "hold_s", 0.0) or 0.0))
        self._written: tuple[int, tuple[Setpoint, ...], float] | None = None   # (epoch, setpoints, t) acked

        mod = profile.modulation
        self._mod = mod
        self._channels = profile.channel_numbers
        self._muscles = tuple(c.muscle for c in profile.channels)
        self._index_of_muscle = {m: i for i, m in enumerate(self._muscles)}
        self._lo = tuple(c.range_(mod)[0] for c in profile.channels)
        self._hi = tuple(c.range_(mod)[1] for c in profile.channels)
        self._fixed = tuple(c.fixed(mod) for c in profile.channels)
        if mod == "current":
            self._step = float(limits.current_step_ma)
            self._device_max = float(limits.current_ma[1])
            self._min_on = max(0.0, float(limits.current_ma[0]))
        else:
            self._step = float(limits.pulse_width_step_us)
            self._device_max = float(limits.pulse_width_us[1])
            self._min_on = float(limits.pulse_width_us[0])
        caps = effective_caps(profile, limits)
        self._cap = tuple(caps[ch][0] for ch in self._channels)
        self._cap_reason = tuple(caps[ch][1] for ch in self._channels)
        self._slew = profile.slew_per_s
        self._ramp_s = profile.ramp_s
        self._dead_band = profile.dead_band
        self._zero = self._zero_setpoints()

        self._lock = threading.RLock()       # state; re-entrant: a signal handler may run inside command()
        self._write_lock = threading.Lock()  # held by the writer around `_write`, and by arm/resume re-opening
        self._slot_cv = threading.Condition(self._lock)
        self._state = GovernorState.closed
        self._epoch = 0
        self._seq = 0
        self._faults: list[Fault] = []
        self.events: deque[GovernorEvent] = deque(maxlen=10000)
        self._last = [0.0] * len(self._channels)
        self._last_t = 0.0
        self._ramp_t0 = 0.0
        self._last_cmd_t = 0.0
        self._slot: tuple[int, tuple[Setpoint, ...]] | None = None
        self._last_ack: WriteAck | None = None
        self._write_started: float | None = None
        self._driver_stopped = True
        self._clamping: set[tuple[int, str]] = set()
        self._stop_threads = threading.Event()
        self._writer: threading.Thread | None = None
        self._watchdog: threading.Thread | None = None

    # -- helpers -------------------------------------------------------------------------------------------
    def _floor(self, v: float) -> float:
        return math.floor(v / self._step + _EPS) * self._step

    def _ceil(self, v: float) -> float:
        return math.ceil(v / self._step - _EPS) * self._step

    def _zero_setpoints(self) -> tuple[Setpoint, ...]:
        if self._mod == "current":
            return tuple(Setpoint(ch, 0.0, self._fixed[i]) for i, ch in enumerate(self._channels))
        return tuple(Setpoint(ch, 0.0, max(self._lo[i], self._min_on)) for i, ch in enumerate(self._channels))

    def _setpoint(self, i: int, value: float) -> Setpoint:
        ch = self._channels[i]
        if value <= 0.0:
            return self._zero[i]
        if self._mod == "current":
            return Setpoint(ch, value, self._fixed[i])
        return Setpoint(ch, self._fixed[i], value)

    def _event(self, kind: str, detail: str, t: float | None = None) -> None:
        ev = GovernorEvent(self._clock() if t is None else t, kind, detail)
        self.events.append(ev)
        if self._on_event is not None:
            try:
                self._on_event(ev)
            except Exception:  # an observer must never break the safety path
                log.exception("governor event observer failed on %s", ev)

    # -- public state ----------------------------------------------------------------------------------------
    @property
    def state(self) -> GovernorState:
        return self._state

    @property
    def faults(self) -> tuple[Fault, ...]:
        """The latched faults (cleared by a re-arm)."""
        with self._lock:
            return tuple(self._faults)

    @property
    def channels(self) -> tuple[int, ...]:
        return self._channels

    @property
    def caps(self) -> dict[int, tuple[float, str]]:
        """Per channel: the cap in the profile's unit and what sets it."""
        return {ch: (self._cap[i], self._cap_reason[i]) for i, ch in enumerate(self._channels)}

    @property
    def last_ack(self) -> WriteAck | None:
        return self._last_ack

    def stimulator_status(self):
        return self._driver.status()

    # -- lifecycle --------------------------------------------------------------------------------------------
    def open(self) -> "Governor":
        """Open the stimulator (all channels at zero) and start the threads; the governor is DISARMED."""
        with self._lock:
            if self._state is not GovernorState.closed:
                return self
        # before the device is touched: a simulated participant's profile on a device that may be real
        if getattr(self.profile, "simulated", False) and not self.simulated_device \
                and not self.simulated_profile_override:
            raise ConfigError(
                f"profile {self.profile.source}: it is a simulated participant's ({self.profile.person}, "
                f"simulated = true: its numbers were measured on nobody) and the stimulator ({self.limits.name}) may be a real "
                f"one: refused. Use the person's own profile (made with `alfs stim-check` on them); to drive a "
                f"real device with it anyway (bench tests without a person), give the reason with "
                f"--allow-simulated-profile REASON (recorded)")
        self._driver.set_fault_callback(self._on_driver_fault)
        self._driver.open(self.profile.frequency_hz, self._channels, timeout_s=self.open_timeout_s)
        with self._lock:
            self._driver_stopped = False
            self._state = GovernorState.disarmed
            self._last_cmd_t = self._clock()
            self._stop_threads.clear()
        if self._install:
            _register_live(self)
        if self._threads_enabled:
            self._writer = threading.Thread(target=self._writer_loop, name="stim-governor-writer", daemon=True)
            self._watchdog = threading.Thread(target=self._watchdog_loop, name="stim-governor-watchdog",
                                              daemon=True)
            self._writer.start()
            self._watchdog.start()
        sim = ""
        if getattr(self.profile, "simulated", False):
            sim = (f"; simulated profile on {self.simulated_device}" if self.simulated_device else
                   f"; SIMULATED PROFILE ON A DEVICE THAT MAY BE REAL, operator's override: "
                   f"{self.simulated_profile_override}")
        self._event("open", f"stimulator {self.limits.name}, channels {list(self._channels)}, "
                            f"{self.profile.frequency_hz:g} Hz, watchdog {self.watchdog_s * 1000:.0f} ms{sim}")
        log.info("governor open: %s, channels %s, disarmed", self.limits.name, list(self._channels))
        return self

    def close(self) -> None:
        """Zero and stop the stimulator, end the threads, release the driver. Safe to call twice."""
        with self._lock:
            if self._state is GovernorState.closed:
                return
            self._state = GovernorState.closed
            self._epoch += 1
            self._slot = None
            self._last = [0.0] * len(self._channels)
            self._stop_threads.set()
            self._slot_cv.notify_all()
        self._stop_driver()
        for t in (self._writer, self._watchdog):
            if t is not None and t is not threading.current_thread():
                t.join(timeout=self.write_timeout_s + 1.0)
        try:
            self._driver.close()
        except Exception:
            log.exception("closing the stimulator driver failed (it was stopped first)")
        _unregister_live(self)
        self._event("close", "stimulator stopped and released")
        log.info("governor closed: stimulator stopped")

    def __enter__(self) -> "Governor":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is not None and not isinstance(exc, (KeyboardInterrupt, SystemExit)):
            self.fault(FaultKind.exception, f"{type(exc).__name__}: {exc}")
        elif isinstance(exc, KeyboardInterrupt):
            self.fault(FaultKind.signal, "interrupted (Ctrl-C)")
        self.close()

    # -- operator actions -------------------------------------------------------------------------------------
    def arm(self, reason: str) -> None:
        """Allow stimulation (from DISARMED, or FAULT: this re-arm clears the latched faults). The start
        ramp begins now. Raises StimulatorError if the stimulator cannot be re-initialised."""
        if not isinstance(reason, str) or not reason.strip():
            raise ConfigError("arming needs a reason (who and why), e.g. arm('therapist: session start')")
        with self._lock:
            if self._state is GovernorState.closed:
                raise StimulatorError("the governor is closed: open it before arming")
            if self._state in (GovernorState.armed, GovernorState.paused):
                return
        self._reopen_driver()
        with self._lock:
            if self._state is GovernorState.closed:
                raise StimulatorError("the governor was closed while arming")
            cleared = [f"{f.kind.value}: {f.detail}" for f in self._faults]
            self._faults.clear()
            t_armed = self._start_stimulating_locked()
        # the event carries the ramp's start (one clock read): `alfs replay` re-runs the governor from it
        self._event("arm", reason.strip() + (f" (cleared faults: {'; '.join(cleared)})" if cleared else ""),
                    t_armed)
        log.warning("stimulation ARMED: %s%s", reason.strip(), f" (cleared: {cleared})" if cleared else "")

    def disarm(self, reason: str) -> None:
        """Stop stimulating (zero at once, device stopped); not a fault. From any open state but FAULT."""
        with self._lock:
            if self._state in (GovernorState.closed, GovernorState.fault):
                return
            self._to_zero_locked(GovernorState.disarmed)
        self._stop_driver()
        self._event("disarm", reason)
        log.warning("stimulation disarmed: %s", reason)

    def pause(self) -> None:
        """ARMED -> PAUSED: zero at once (device stopped); `resume()` ramps up again."""
        with self._lock:
            if self._state is not GovernorState.armed:
                return
            self._to_zero_locked(GovernorState.paused)
        self._stop_driver()
        self._event("pause", "operator pause")
        log.info("stimulation paused")

    def resume(self) -> None:
        """PAUSED -> ARMED, with the start ramp again."""
        with self._lock:
            if self._state is not GovernorState.paused:
                return
        self._reopen_driver()
        with self._lock:
            if self._state is not GovernorState.paused:
                return
            t_resumed = self._start_stimulating_locked()
        self._event("resume", "operator resume", t_resumed)
        log.info("stimulation resumed (ramp %.1f s)", self._ramp_s)

    def fault(self, kind: FaultKind, message: str = "") -> Fault:
        """Latch a fault: zero at once (no ramp down), stimulator stopped, until `arm()`. Any thread."""
        if not isinstance(kind, FaultKind):
            kind = FaultKind(kind)
        f = Fault(kind, str(message), self._clock(), threading.current_thread().name)
        with self._lock:
            if self._state is GovernorState.closed:
                log.error("fault after close (stimulator already stopped): %s", f)
                return f
            self._faults.append(f)
            self._to_zero_locked(GovernorState.fault)
        self._stop_driver()
        self._event("fault", f"{kind.value}: {f.detail}", f.t_s)
        log.error("STIMULATION STOPPED: %s", f.message)
        return f

    # -- the control loop's call ---------------------------------------------------------------------------------
    def command(self, activations: Mapping[str, float] | Sequence[float], t_s: float) -> GovernedCommand:
        """Govern one tick of muscle activations (0-1): a mapping muscle -> activation (muscles without
        a channel are ignored, channels without an entry get 0) or a sequence in `MUSCLE_NAMES` order.
        Returns what was decided; never blocks on the device."""
        acts: list[float] = [0.0] * len(self._channels)
        bad: str | None = None
        if isinstance(activations, Mapping):
            items = list(activations.items())
        else:
            try:
                seq = list(activations)
            except TypeError:
                seq = []
            if len(seq) != len(MUSCLE_NAMES):
                seq = None
                bad = f"expected {len(MUSCLE_NAMES)} activations in the order {list(MUSCLE_NAMES)}"
            items = list(zip(MUSCLE_NAMES, seq)) if seq is not None else []
        for m, a in items:
            i = self._index_of_muscle.get(m)
            if i is None and m not in MUSCLE_NAMES:
                bad = f"unknown muscle {m!r} (expected one of {list(MUSCLE_NAMES)})"
                break
            if isinstance(a, bool) or not isinstance(a, (int, float)) or not math.isfinite(a) \
                    or a < 0.0 or a > 1.0 + _EPS:
                where = f"channel {self._channels[i]} ({m})" if i is not None else f"{m} (no channel)"
                bad = f"{where}: activation {a!r} (expected a finite number in [0, 1])"
                break
            if i is not None:
                acts[i] = float(a)
        return self._govern(acts, None, t_s, bad)

    def command_intensities(self, intensities: Mapping[int, float], t_s: float) -> GovernedCommand:
        """Govern explicit intensities per channel (mA, or µs with pulse-width modulation), for the
        threshold procedure: same caps, ramp, slew and faults as `command`; no mapping."""
        req: list[float] = [0.0] * len(self._channels)
        bad: str | None = None
        index = {ch: i for i, ch in enumerate(self._channels)}
        for ch, v in intensities.items():
            i = index.get(ch)
            if i is None:
                bad = f"channel {ch!r} is not in the profile (channels {list(self._channels)})"
                break
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0.0 \
                    or v > self._device_max + _EPS:
                bad = (f"channel {ch}: intensity {v!r} (expected a finite number in 0-{self._device_max:g} "
                       f"{self.profile.unit})")
                break
            req[i] = float(v)
        return self._govern(None, req, t_s, bad)

    def _govern(self, acts, intensities, t_s: float, bad: str | None) -> GovernedCommand:
        n = len(self._channels)
        if acts is not None and bad is None:
            lo, hi, d = self._lo, self._hi, self._dead_band
            requested = [map_unchecked(min(1.0, acts[i]), lo[i], hi[i], d) for i in range(n)]
        elif intensities is not None and bad is None:
            requested = [float(v) for v in intensities]
        else:
            requested = [0.0] * n
        activation = tuple(acts) if acts is not None else (None,) * n
        try:
            t_in = float(t_s)
        except (TypeError, ValueError):
            t_in = float("nan")
        raised: Fault | None = None
        if bad is not None:
            raised = self.fault(FaultKind.invalid_command, bad)
        clamps: list[Clamp] = []
        with self._lock:
            # read under the lock: command times and arm/fault transitions are then in one order, the order
            # `alfs replay` re-runs them in
            now = self._clock()
            self._seq += 1
            seq = self._seq
            self._last_cmd_t = now
            state = self._state
            if state is GovernorState.armed:
                values = self._limit_locked(requested, now, clamps)
                governed = tuple(self._setpoint(i, v) for i, v in enumerate(values))
                self._slot = (self._epoch, governed)
                self._slot_cv.notify()
            else:
                governed = self._zero
            ack = self._last_ack
        if clamps or self._clamping:
            self._log_clamps(clamps, now)
        return GovernedCommand(seq, t_in, now, state, self._channels, activation, tuple(requested), governed,
                               tuple(clamps), ack, raised)

    def _limit_locked(self, requested: list[float], now: float, clamps: list[Clamp]) -> list[float]:
        dt = max(0.0, now - self._last_t)
        if self._ramp_s > 0.0:
            ramp_frac = min(1.0, max(0.0, (now - self._ramp_t0) / self._ramp_s))
        else:
            ramp_frac = 1.0
        out = self._last
        budget = self._slew * dt
        for i, req in enumerate(requested):
            last = out[i]
            g = req
            if g > 0.0:
                cap = self._cap[i]
                if g > cap:
                    g = cap
                    clamps.append(Clamp(self._channels[i], self._cap_reason[i], req, g))
                ramp = cap * ramp_frac
                if g > ramp:
                    g = ramp
                    clamps.append(Clamp(self._channels[i], "ramp", req, g))
                up = last + budget
                if last <= 0.0:
                    up = max(up, self._min_on)  # from zero the device's smallest pulse is allowed
                down = last - budget
                if g > up:
                    g = up
                    clamps.append(Clamp(self._channels[i], "slew", req, g))
                elif g < down:
                    g = down
                    clamps.append(Clamp(self._channels[i], "slew", req, g))
                # quantise towards the previous value: never past the cap, the ramp or the slew band
                g = self._floor(g) if g >= last else self._ceil(g)
                if g < self._min_on or g <= 0.0:
                    if g > 0.0:
                        clamps.append(Clamp(self._channels[i], "below_device_min", req, 0.0))
                    g = 0.0
            out[i] = g
        self._last_t = now
        return list(out)

    def _log_clamps(self, clamps: list[Clamp], now: float) -> None:
        active = {(c.channel, c.reason) for c in clamps}
        if log.isEnabledFor(TRACE):
            for c in clamps:
                log.log(TRACE, "clamp ch%d %s: %.3f -> %.3f", c.channel, c.reason, c.requested, c.governed)
        for key in sorted(active - self._clamping):
            self._event("clamp_start", f"channel {key[0]}: {key[1]}", now)
            log.info("channel %d limited by %s", key[0], key[1])
        for key in sorted(self._clamping - active):
            self._event("clamp_end", f"channel {key[0]}: {key[1]}", now)
            log.info("channel %d no longer limited by %s", key[0], key[1])
        self._clamping = active

    # -- internals: state changes ---------------------------------------------------------------------------
    def _to_zero_locked(self, state: GovernorState) -> None:
        self._state = state
        self._epoch += 1
        self._slot = None
        self._last = [0.0] * len(self._channels)

    def _start_stimulating_locked(self) -> float:
        """ARMED from now (returned: the ramp's start, also the arm/resume event's time)."""
        now = self._clock()
        self._state = GovernorState.armed
        self._epoch += 1
        self._slot = None
        self._last = [0.0] * len(self._channels)
        self._last_t = now
        self._ramp_t0 = now
        self._last_cmd_t = now
        return now

    def _stop_driver(self) -> None:
        with self._lock:
            self._driver_stopped = True
        try:
            self._driver.stop()
        except Exception:  # the contract says stop() never raises; if it does, say so loudly
            log.exception("the stimulator's stop() raised: its own watchdog must stop it")

    def _reopen_driver(self) -> None:
        with self._write_lock:  # no write in flight while the device is re-initialised
            with self._lock:
                needed = self._driver_stopped
            if needed:
                self._driver._reenable(self.profile.frequency_hz, self._channels, timeout_s=self.open_timeout_s)
                with self._lock:
                    self._driver_stopped = False

    def _on_driver_fault(self, message: str, kind: str | None = None) -> None:
        try:
            fk = FaultKind(kind) if kind else FaultKind.stimulator_error
        except ValueError:
            fk = FaultKind.stimulator_error
        self.fault(fk, message)

    # -- internals: threads -------------------------------------------------------------------------------------
    def _service_writer(self, wait_s: float | None = 0.0) -> bool:
        """Send the newest governed setpoints, if any (the writer thread's step). True if it wrote."""
        with self._slot_cv:
            if self._slot is None and wait_s:
                self._slot_cv.wait(wait_s)
            if self._slot is None:
                return False
        with self._write_lock:
            with self._lock:
                slot, self._slot = self._slot, None
                if slot is None:
                    return False
                epoch, setpoints = slot
                if epoch != self._epoch or self._state is not GovernorState.armed:
                    return False
                now = self._clock()
                w = self._written
                if w is not None and w[0] == epoch and w[1] == setpoints and now - w[2] < self._hold_s:
                    self.writes_held += 1      # the device holds these already (same arming, acknowledged)
                    return False
                self._write_started = now
            try:
                ack = self._driver._write(setpoints)
            except Exception as exc:  # noqa: BLE001 - every failure of the device path is a fault
                with self._lock:
                    self._write_started = None
                    current = epoch == self._epoch
                if current and not (isinstance(exc, StimulatorStoppedError) and self._state is GovernorState.fault):
                    self.fault(fault_kind_for(exc), str(exc))
                else:
                    log.info("write from an earlier state failed after the stop (ignored): %s", exc)
                return True
            with self._lock:
                self._write_started = None
                self._last_ack = ack
                self.writes += 1
                self._written = (epoch, tuple(setpoints), now)
            if self._on_ack is not None:
                try:
                    self._on_ack(ack)
                except Exception:  # an observer must never break the safety path
                    log.exception("governor ack observer failed")
        return True

    def _writer_loop(self) -> None:
        while not self._stop_threads.is_set():
            try:
                self._service_writer(wait_s=0.05)
            except Exception as exc:  # noqa: BLE001
                log.exception("governor writer failed")
                self.fault(FaultKind.exception, f"writer thread: {type(exc).__name__}: {exc}")

    def _service_watchdog(self) -> Fault | None:
        """One watchdog check (the watchdog thread's step): returns the fault it raised, if any."""
        now = self._clock()
        with self._lock:
            state, age = self._state, now - self._last_cmd_t
            started = self._write_started
        if state is GovernorState.armed and age >= self.watchdog_s - self.check_s - self.stop_margin_s - _EPS:
            return self.fault(FaultKind.watchdog, f"no command for {age * 1000:.0f} ms "
                                                  f"(limit {self.watchdog_s * 1000:.0f} ms)")
        if started is not None and now - started > self.write_timeout_s and state is not GovernorState.fault:
            return self.fault(FaultKind.stimulator_silent,
                              f"{self.limits.name}: a write has waited {(now - started) * 1000:.0f} ms for the "
                              f"device (limit {self.write_timeout_s * 1000:.0f} ms)")
        return None

    def _watchdog_loop(self) -> None:
        while not self._stop_threads.wait(self.check_s):
            try:
                self._service_watchdog()
            except Exception as exc:  # noqa: BLE001 - never let the watchdog die silently
                log.exception("governor watchdog check failed")
                try:
                    self._stop_driver()
                finally:
                    self.fault(FaultKind.exception, f"watchdog thread: {type(exc).__name__}: {exc}")


# -- process exit: every live governor stops its stimulator ------------------------------------------------------
_live: "weakref.WeakSet[Governor]" = weakref.WeakSet()
_hooks_installed = False
_previous_signal: dict[int, object] = {}
_previous_thread_hook = None
_previous_sys_hook = None


def _register_live(g: Governor) -> None:
    _live.add(g)
    _install_hooks()


def _unregister_live(g: Governor) -> None:
    _live.discard(g)


def stop_all(reason: str = "process exit") -> None:
    """Zero, stop and close every open governor (the exit hooks call this)."""
    for g in list(_live):
        try:
            if g.state is not GovernorState.closed:
                log.warning("%s: stopping the stimulator", reason)
                g.close()
        except Exception:
            log.exception("stopping a governor at %s failed", reason)


def _fault_all(kind: FaultKind, detail: str) -> None:
    for g in list(_live):
        try:
            g.fault(kind, detail)
        except Exception:
            log.exception("fault on %s failed", kind.value)


class SignalExit(SystemExit):
    """Raised in the main thread by the exit handlers for a signal that ends the process (SIGTERM, SIGHUP,
    SIGQUIT), after every live governor was zeroed; exit code 128 + the signal number, as a shell reports
    a process killed by it. `signum` and `name` say which (the session prints its summary with it)."""

    def __init__(self, signum: int):
        super().__init__(128 + int(signum))
        self.signum = int(signum)
        self.name = signal.Signals(signum).name


#: Signals whose default action ends the process: each zeroes every live governor first.
EXIT_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT") if hasattr(signal, n))
#: Ctrl-Z: zero first, then suspend (the default action).
SUSPEND_SIGNAL = getattr(signal, "SIGTSTP", None)

_SIGNAL_DETAIL = {"SIGINT": "SIGINT received (Ctrl-C)", "SIGTERM": "SIGTERM received (the program was asked to end)",
                  "SIGHUP": "SIGHUP received (the terminal closed or the ssh connection dropped)",
                  "SIGQUIT": "SIGQUIT received (Ctrl-\\)",
                  "SIGTSTP": "SIGTSTP received (Ctrl-Z): stimulation stopped before the program was suspended; "
                             "after `fg`, re-arm with a reason"}


def suspend_process() -> None:
    """The default action of SIGTSTP, from inside a handler: stop this process now; returns after SIGCONT
    with the handler that was installed (the outermost of a chain) installed again."""
    installed = signal.getsignal(SUSPEND_SIGNAL)
    signal.signal(SUSPEND_SIGNAL, signal.SIG_DFL)
    try:
        os.kill(os.getpid(), SUSPEND_SIGNAL)
    finally:
        signal.signal(SUSPEND_SIGNAL, installed)


def _signal_handler(signum, frame):
    name = signal.Signals(signum).name
    _fault_all(FaultKind.signal, _SIGNAL_DETAIL.get(name, f"{name} received"))
    prev = _previous_signal.get(signum)
    if callable(prev):
        prev(signum, frame)
    elif prev == signal.SIG_IGN:
        return
    elif signum == signal.SIGINT:
        raise KeyboardInterrupt
    elif signum == SUSPEND_SIGNAL:
        suspend_process()
    else:
        raise SignalExit(signum)


def _thread_excepthook(args):
    if args.exc_type is not SystemExit:
        _fault_all(FaultKind.exception, f"uncaught {args.exc_type.__name__} in thread "
                                        f"{getattr(args.thread, 'name', '?')}: {args.exc_value}")
    if _previous_thread_hook is not None:
        _previous_thread_hook(args)


def _sys_excepthook(exc_type, exc, tb):
    if not issubclass(exc_type, (KeyboardInterrupt, SystemExit)):
        _fault_all(FaultKind.exception, f"uncaught {exc_type.__name__}: {exc}")
    if _previous_sys_hook is not None:
        _previous_sys_hook(exc_type, exc, tb)


def _install_hooks() -> None:
    global _hooks_installed, _previous_thread_hook, _previous_sys_hook
    if _hooks_installed:
        return
    _hooks_installed = True
    atexit.register(stop_all, "process exit")
    register_pre_join = getattr(threading, "_register_atexit", None)
    if register_pre_join is not None:  # runs before the interpreter waits for non-daemon threads
        try:
            register_pre_join(stop_all, "process exit")
        except RuntimeError:
            pass
    _previous_thread_hook = threading.excepthook
    threading.excepthook = _thread_excepthook
    _previous_sys_hook = sys.excepthook
    sys.excepthook = _sys_excepthook
    if threading.current_thread() is threading.main_thread():
        for sig in EXIT_SIGNALS + ((SUSPEND_SIGNAL,) if SUSPEND_SIGNAL is not None else ()):
            prev = signal.getsignal(sig)
            if prev is _signal_handler:
                continue
            _previous_signal[sig] = prev
            signal.signal(sig, _signal_handler)
    else:
        log.warning("governor opened outside the main thread: signal handlers not installed "
                    "(atexit and the watchdog still stop the stimulator)")


def install_exit_hooks() -> None:
    """Install the process-exit hooks now (they are installed by the first `Governor.open` anyway): a
    session without a stimulator calls it too, so that SIGTERM/SIGHUP/SIGQUIT end it through `SignalExit`
    (summary printed, recording closed) instead of killing it. Main thread only for the signals."""
    _install_hooks()
