"""The stimulator interface every driver implements, and the registry of drivers by spec string.

Shape taken from python-can's BusABC + interface registry: one abstract class per role, backends
register under a name, a spec string picks one (``rehastim2:/dev/ttyUSB0``,
``canopen:slcan:/dev/ttyACM0:node=5``, ``canopen:virtual:node=5``, ``sim``).

Safety contract (docs/safety.md): a driver has NO public method that sends a non-zero intensity.
Setpoints reach a device only through `alfs.stim.governor.Governor`, which owns the driver and
calls its package-private `_write`. What a driver offers publicly is always safe: `open`
(stimulation off), `stop` (zero all channels and stop the device), `status`, `close` (stops first).
A test walks every registered driver and checks this.

Stop is sticky (a second layer under the governor's latched fault): after `stop()` a driver refuses
every `_write` with a non-zero intensity (`alfs.errors.StimulatorStoppedError`) until the governor
calls `_reenable()` (the operator re-armed or resumed; default: `close()` then `open()`). `stop()` must
be safe to call from any thread while another thread is inside `_write` (blocked on a device ack), and
must not wait for that call: it is how the governor's watchdog zeroes a device whose link has stalled.

Public methods beyond `open`, `stop`, `status`, `close` and `set_fault_callback` must be listed in the
class attribute `SAFE_PUBLIC` (read-outs, test knobs that can only make a device fail); the contract
test (host/tests/stim/test_stimulator_contract.py) refuses any other.

Drivers are imported on first use of the registry (`from_spec`, `kinds`): the modules of this package
named in `DRIVER_MODULES` or starting with ``canopen``; each calls `register` when imported.
"""
from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Callable, ClassVar, Sequence


@dataclass(frozen=True)
class DeviceLimits:
    """What the device itself accepts (its datasheet / client library ranges), per pulse."""

    name: str
    n_channels: int
    current_ma: tuple[float, float]          # (min, max) amplitude, mA
    pulse_width_us: tuple[float, float]      # (min, max), µs
    frequency_hz: tuple[float, float]        # (min, max) stimulation frequency, Hz
    current_step_ma: float = 1.0             # amplitude resolution of the device, mA
    pulse_width_step_us: float = 1.0         # pulse-width resolution, µs


@dataclass(frozen=True)
class Setpoint:
    """One channel's pulse for the next update: 1-based `channel`, amplitude and width (0 mA = off)."""

    channel: int
    current_ma: float
    pulse_width_us: float


@dataclass(frozen=True)
class WriteAck:
    """What the device confirmed for one `_write`: the setpoints as acknowledged and when (host monotonic s)."""

    t_host_s: float
    setpoints: tuple[Setpoint, ...]


@dataclass(frozen=True)
class StimulatorStatus:
    """A snapshot for the view and the recorder."""

    open: bool
    stimulating: bool                        # the device is delivering pulses (some channel > 0 mA)
    last_ack_host_s: float | None
    fault: str | None                        # the last device-side fault, None if none


#: Called by a driver, from any thread, when the device reports or shows a fault (NACK, error reply,
#: EMCY, silence, port gone): ``callback(message, kind)``. `message` is operator-readable and names the
#: device/port; `kind` is the name of an `alfs.stim.faults.FaultKind` (e.g. ``"stimulator_error"``,
#: ``"stimulator_silent"``, ``"port_gone"``) or None (then taken as ``"stimulator_error"``).
FaultCallback = Callable[[str, "str | None"], None]


class Stimulator(abc.ABC):
    """Abstract stimulator. Subclasses set `limits` and implement the underscored methods."""

    limits: ClassVar[DeviceLimits]
    SAFE_PUBLIC: ClassVar[tuple[str, ...]] = ()
    #: The longest one `_write` may block (s): the governor calls a longer one a silent stimulator
    #: (its limit is this plus 50 ms, at least 250 ms).
    max_write_s: float = 0.2
    #: How long the device keeps applying the last setpoints it acknowledged without being sent them again
    #: (s). The governor's writer skips a write identical to the last acknowledged one of the same arming
    #: until this has passed since that write; 0 (the default): every command is written. A device with a
    #: setpoint deadline (CANopen RPDO event timer) keeps 0.
    hold_s: float = 0.0

    def __init__(self) -> None:
        self._on_fault: FaultCallback | None = None

    # -- public, always safe ------------------------------------------------------------------
    @abc.abstractmethod
    def open(self, frequency_hz: float, channels: Sequence[int], timeout_s: float = 2.0) -> None:
        """Connect and configure the listed channels at `frequency_hz`, all at zero.

        Raises `alfs.errors.StimulatorError` naming the port/node when the device does not answer
        within `timeout_s`.
        """

    @abc.abstractmethod
    def stop(self) -> None:
        """Zero every channel and stop the device's stimulation. Never raises; safe to call twice."""

    @abc.abstractmethod
    def status(self) -> StimulatorStatus:
        """Current state (no I/O beyond what is already buffered)."""

    @abc.abstractmethod
    def close(self) -> None:
        """`stop`, then release the port/bus. Safe to call twice."""

    def set_fault_callback(self, callback: FaultCallback | None) -> None:
        """The governor registers here to hear of device faults."""
        self._on_fault = callback

    def _report_fault(self, message: str, kind: str | None = None) -> None:
        if self._on_fault is not None:
            self._on_fault(message, kind)

    # -- package-private: the governor's road to the device ---------------------------------
    @abc.abstractmethod
    def _write(self, setpoints: Sequence[Setpoint]) -> WriteAck:
        """Send one update for all configured channels (already governed) and wait for the device to
        confirm it. Raises StimulatorError (a subclass says which: nack, silent, corrupt, port gone,
        stopped); never blocks longer than the device's maximum response time plus a margin."""

    def _reenable(self, frequency_hz: float, channels: Sequence[int], timeout_s: float = 2.0) -> None:
        """After `stop()`, make the driver ready to stimulate again: the governor calls this (and only
        this) when the operator re-arms or resumes. Default: `close()` then `open()`. A driver whose
        `open()` re-initialises a device that is already open overrides this with `open()`."""
        self.close()
        self.open(frequency_hz, channels, timeout_s)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_REGISTRY: dict[str, Callable[[str], Stimulator]] = {}

#: Modules of this package that register drivers when imported (plus every ``canopen*`` module).
DRIVER_MODULES = ("sim", "rehastim2")
_loaded = False


def _load_drivers() -> None:
    global _loaded
    if _loaded:
        return
    import importlib
    import pkgutil
    import alfs.stim as package
    for info in pkgutil.iter_modules(package.__path__):
        if info.name in DRIVER_MODULES or info.name.startswith("canopen"):
            importlib.import_module(f"{package.__name__}.{info.name}")
    _loaded = True


def register(kind: str, factory: Callable[[str], Stimulator]) -> None:
    """Register `factory(rest_of_spec) -> Stimulator` under `kind` (the spec's text before the first ':')."""
    _REGISTRY[kind] = factory


def kinds() -> list[str]:
    _load_drivers()
    return sorted(_REGISTRY)


def from_spec(spec: str) -> Stimulator:
    """The (unopened) driver a spec string names; ConfigError listing the known kinds otherwise."""
    from alfs.errors import ConfigError
    _load_drivers()
    kind, _, rest = spec.partition(":")
    try:
        factory = _REGISTRY[kind]
    except KeyError:
        raise ConfigError(f"--stimulator {spec!r}: unknown kind {kind!r}, expected one of {kinds()} "
                          f"(e.g. rehastim2:/dev/ttyUSB0, canopen:slcan:/dev/ttyACM0:node=5, sim)") from None
    return factory(rest)
