"""Driver for a CANopen stimulator node of the ALFS profile (docs/stimulator_canopen.md), on `canopen`.

Spec strings (registered under the kind ``canopen``)::

    canopen:slcan:/dev/ttyACM0:node=5            a CANable or other slcan adapter, 500 kbit/s
    canopen:slcan:/dev/ttyACM0:node=5@250000     ... at another CAN bitrate
    canopen:virtual:node=5                       python-can's in-process virtual bus (simulated node)
    canopen:virtual:node=5:channel=NAME          ... on a named virtual channel

Optional ``:settle_s=S`` (slcan only): seconds to wait after opening the serial port before the first
command (python-can's default is 2 s, for adapters that reset when the port opens; a CANable needs 0).

What the host does on the bus (the node's side is in the doc):

- a heartbeat every 25 ms as node 0x7F and SYNC at the stimulation frequency, both from one thread
  of this driver (not python-can's periodic sending). Neither carries a setpoint: a setpoint is sent
  only by `_write`, i.e. by the governor's tick, with an alive counter that changes every time. If the
  host's control loop hangs, the node sees SYNCs without a fresh setpoint and does not pulse;
  if the whole process hangs or dies, SYNC and heartbeat stop and the node zeroes within 100 ms.
- SYNC is never sent in the middle of one `_write`'s frames (one lock), so the channels of one tick
  are always used at the same SYNC.
- faults reach the governor through the fault callback with an operator message: EMCY from the node,
  the node's heartbeat missing for 100 ms or the node leaving OPERATIONAL, a fault bit in the node's
  status, CAN error frames, the adapter refusing to transmit (slcan BELL), the adapter gone.

No public method sends a non-zero intensity; `stop()` sends zero setpoints and NMT "stop" (the
highest-priority frame on the bus), never raises, never waits for a `_write` in another thread, and
is sticky: non-zero setpoints are refused (`StimulatorStoppedError`) until the governor calls
`_reenable()` after the operator re-armed. A device fault makes the driver stopped in the same way.

`_write` returns once the frames are handed to the adapter (CAN has no per-frame answer to wait
for); the node's acknowledgement is its TPDO after the next SYNC: `status().last_ack_host_s` and
`applied()`. Every send is bounded (`SEND_TIMEOUT_S` on slcan), so no call blocks on a stalled
adapter.
"""
from __future__ import annotations

import logging
import math
import os
import queue
import re
import threading
import time
from dataclasses import dataclass
from typing import Callable, ClassVar, Sequence

import can

from alfs.errors import (ConfigError, StimulatorError, StimulatorNackError, StimulatorPortError,
                         StimulatorSilentError, StimulatorStoppedError)
from alfs.stim import canopen_profile as P
from alfs.stim.stimulator import (DeviceLimits, Setpoint, Stimulator, StimulatorStatus, WriteAck,
                                  register)

log = logging.getLogger(__name__)

DEFAULT_BITRATE = 500_000
DEFAULT_VIRTUAL_CHANNEL = "alfs-canopen"
SEND_TIMEOUT_S = 0.1        #: a serial write to the adapter that takes longer: the adapter is stalled (fault)

#: Node faults that the previous host's leaving causes (its heartbeat and SYNC stop when it exits, by any
#: path): `open` resets these by itself. Any other fault latched in the node when this program opens it
#: (output stage: over-current or open electrode, internal, a setpoint out of range, ...) is the node's
#: own finding, not this host's: `open` leaves it latched, the driver stays stopped with the operator's
#: message (`status().fault`), and only the operator's re-arm (`_reenable`) resets it.
AUTO_RESET_FAULTS = frozenset({P.FaultCode.HOST_HEARTBEAT_LOST, P.FaultCode.SYNC_LOST})

# fault kinds (alfs.stim.faults.FaultKind values) of what the driver reports
KIND_ERROR = "stimulator_error"
KIND_SILENT = "stimulator_silent"
KIND_CORRUPT = "stimulator_corrupt"
KIND_PORT_GONE = "port_gone"
KIND_ADAPTER = "can_adapter_error"


def _device_limits(limits: P.ProfileLimits, name: str) -> DeviceLimits:
    return DeviceLimits(name=name, n_channels=limits.n_channels,
                        current_ma=(0.0, limits.max_current_ma),
                        pulse_width_us=(limits.min_pulse_width_us, limits.max_pulse_width_us),
                        frequency_hz=(limits.min_frequency_hz, limits.max_frequency_hz),
                        current_step_ma=P.CURRENT_LSB_MA, pulse_width_step_us=P.PULSE_WIDTH_LSB_US)


# -- spec strings -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CanopenSpec:
    interface: str          # "slcan" | "virtual"
    channel: str            # serial port or virtual channel name
    node_id: int
    bitrate: int | None
    settle_s: float

    @property
    def where(self) -> str:
        return f"{self.interface}:{self.channel}"


def parse_spec(rest: str) -> CanopenSpec:
    """Parse the part of a ``canopen:...`` spec after ``canopen:``; ConfigError naming what is wrong."""
    full = f"canopen:{rest}"
    expected = ("expected canopen:slcan:PORT:node=N[@BITRATE] or canopen:virtual:node=N[:channel=NAME], "
                "e.g. canopen:slcan:/dev/ttyACM0:node=5")
    interface, _, tail = rest.partition(":")
    if interface not in ("slcan", "virtual"):
        raise ConfigError(f"--stimulator {full!r}: unknown CAN interface {interface!r}; {expected}")
    parts = tail.split(":") if tail else []
    first_opt = next((i for i, p in enumerate(parts) if "=" in p), len(parts))
    port = ":".join(parts[:first_opt])
    options: dict[str, str] = {}
    for part in parts[first_opt:]:
        key, eq, value = part.partition("=")
        if not eq or not key:
            raise ConfigError(f"--stimulator {full!r}: option {part!r} is not key=value; {expected}")
        if key in options:
            raise ConfigError(f"--stimulator {full!r}: option {key!r} given twice")
        options[key] = value
    allowed = {"slcan": {"node", "settle_s"}, "virtual": {"node", "channel"}}[interface]
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise ConfigError(f"--stimulator {full!r}: unknown option(s) {unknown} for {interface} "
                          f"(allowed: {sorted(allowed)}); {expected}")
    if "node" not in options:
        raise ConfigError(f"--stimulator {full!r}: missing node=N (the stimulator's CANopen node-ID); {expected}")
    node_text, at, bitrate_text = options["node"].partition("@")
    try:
        node_id = int(node_text, 0)
    except ValueError:
        raise ConfigError(f"--stimulator {full!r}: node={node_text!r} is not a number; {expected}") from None
    if not 1 <= node_id <= 126:
        raise ConfigError(f"--stimulator {full!r}: node={node_id} out of range, expected 1-126 "
                          f"(0x7F is the host's own node-ID)")
    bitrate = None
    if at:
        if interface != "slcan":
            raise ConfigError(f"--stimulator {full!r}: a bitrate (@{bitrate_text}) only applies to slcan")
        try:
            bitrate = int(bitrate_text)
        except ValueError:
            raise ConfigError(f"--stimulator {full!r}: bitrate {bitrate_text!r} is not a number") from None
        from can.interfaces.slcan import slcanBus
        if bitrate not in slcanBus._BITRATES:
            raise ConfigError(f"--stimulator {full!r}: bitrate {bitrate} not supported by slcan adapters, "
                              f"expected one of {sorted(slcanBus._BITRATES)}")
    if interface == "slcan":
        if not port:
            raise ConfigError(f"--stimulator {full!r}: missing the serial port of the adapter; {expected}")
        settle_s = 2.0
        if "settle_s" in options:
            try:
                settle_s = float(options["settle_s"])
            except ValueError:
                settle_s = -1.0
            if not 0.0 <= settle_s <= 10.0:
                raise ConfigError(f"--stimulator {full!r}: settle_s={options['settle_s']!r}, expected seconds 0-10")
        return CanopenSpec("slcan", port, node_id, bitrate or DEFAULT_BITRATE, settle_s)
    if port:
        raise ConfigError(f"--stimulator {full!r}: the virtual bus takes no port ({port!r}); {expected}")
    return CanopenSpec("virtual", options.get("channel") or DEFAULT_VIRTUAL_CHANNEL, node_id, None, 0.0)


# -- slcan: python-can's bus, plus noticing the adapter's error replies -------------------------------
#: What a classic-CAN slcan adapter sends the host, whole (terminator included): a received frame (data
#: length exactly its DLC, upper-case hex, an optional 4-digit ``Z1`` time stamp), or a reply (CR, BELL,
#: ``z``/``Z`` transmit confirmations, ``F``/``V``/``N`` answers). slcan lines have no checksum, so this
#: grammar is the host's only check of a line from a disturbed serial link: python-can's own parser
#: accepts a frame whose data is shorter than its DLC, ignores trailing junk and drops unknown lines
#: silently.
_SLCAN_DATA_LINE = re.compile(r"(?:t[0-7][0-9A-F]{2}|[Tx][01][0-9A-F]{7})([0-8])([0-9A-F]*)")
_SLCAN_REMOTE_LINE = re.compile(r"(?:r[0-7][0-9A-F]{2}|R[01][0-9A-F]{7})[0-8](?:[0-9A-F]{4})?")
_SLCAN_REPLY_LINE = re.compile(r"[zZ]?|F[0-9A-F]{2}|[VN][0-9A-Za-z]{4}")


def slcan_line_problem(line: str) -> str | None:
    """Why `line` (as python-can's ``_read`` returns it, terminator included) is not a line an slcan
    adapter sends; None when it is well-formed."""
    if line == "\a":
        return None
    body, end = line[:-1], line[-1:]
    if end != "\r":
        return "not ended by CR"
    data = _SLCAN_DATA_LINE.fullmatch(body)
    if data is not None:
        n_hex, dlc = len(data.group(2)), int(data.group(1))
        return None if n_hex in (2 * dlc, 2 * dlc + 4) else f"DLC {dlc} but {n_hex} hex digits"
    if _SLCAN_REMOTE_LINE.fullmatch(body) or _SLCAN_REPLY_LINE.fullmatch(body):
        return None
    return "not a classic-CAN slcan frame or reply"


def _make_slcan_bus(port: str, bitrate: int, settle_s: float, on_error_reply: Callable[[], None],
                    on_garbled: Callable[[Exception], None] = lambda exc: None) -> can.BusABC:
    """python-can's slcan bus; the adapter's BELL replies (transmit refused) are reported, and so is a
    garbled line (`slcan_line_problem`: dropped, never made into a frame; otherwise python-can would end
    its receive thread with a ValueError, or pass on a frame with missing data).

    python-can's slcanBus reads the adapter's replies but drops BELL silently; a Lawicel adapter
    answers BELL to a frame it cannot transmit (closed or bus-off), which the host must hear at once.
    The hook wraps python-can's (private) `_read`; a test checks it still sees BELL with the pinned
    python-can.
    """
    from can.interfaces.slcan import slcanBus

    class _SlcanBus(slcanBus):
        def _read(self, timeout):
            try:
                line = super()._read(timeout)
            except can.CanOperationError as exc:
                if not isinstance(exc.__cause__, UnicodeDecodeError):
                    raise
                # a byte that is not ASCII: python-can raises and keeps the bad bytes in its buffer, so
                # every later line would fail too (read as "adapter gone"); drop that line, report it
                line, self._buffer[:] = bytes(self._buffer).decode("ascii", "replace"), b""
            problem = slcan_line_problem(line) if line else None
            if problem is not None:
                # never passed on: python-can would make a frame of what it can parse, or drop it silently
                shown = repr(line) if len(line) <= 40 else f"{line[:32]!r}... ({len(line)} characters)"
                on_garbled(ValueError(f"{shown}: {problem}"))
                return ""
            if line == "\a":
                on_error_reply()
            self.last_line = line
            return line

        def _recv_internal(self, timeout):
            try:
                return super()._recv_internal(timeout)
            except (ValueError, IndexError) as exc:      # a line that is not slcan: a disturbed adapter
                on_garbled(ValueError(f"{getattr(self, 'last_line', '')!r}: {exc}"))
                return None, False

        def send(self, msg, timeout=None):
            # canopen sends with timeout=None (block for ever); a stalled adapter must fail, not hang
            super().send(msg, SEND_TIMEOUT_S if timeout is None else timeout)

        def shutdown(self):
            try:
                super().shutdown()
            finally:
                fd, self._alfs_lock_fd = getattr(self, "_alfs_lock_fd", None), None
                if fd is not None:
                    os.close(fd)

    lock_fd = _lock_adapter_port(port)
    try:
        bus = _SlcanBus(channel=port, bitrate=bitrate, sleep_after_open=settle_s)
    except BaseException:
        if lock_fd is not None:
            os.close(lock_fd)
        raise
    bus._alfs_lock_fd = lock_fd
    return bus


def _lock_adapter_port(port: str) -> int | None:
    """Hold an exclusive lock on the adapter's port for the bus's life (a descriptor of its own, locked with
    ``flock(LOCK_EX | LOCK_NB)`` as pyserial's ``exclusive=True`` does; python-can opens its serial port
    without one). Taken before python-can opens the port: a second program is refused before it can send
    the adapter its close/bitrate/open commands, which would cut the first program's CAN channel.
    None for a pyserial URL (``loop://``: nothing to lock)."""
    import fcntl

    from alfs.link.ports import in_use_message, is_url

    if is_url(port) or os.name != "posix":
        return None
    try:
        fd = os.open(port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError as exc:
        raise StimulatorPortError(f"cannot open the CAN adapter slcan:{port}: {exc.strerror or exc} "
                                  f"(is it plugged in? ls /dev/ttyACM* /dev/ttyUSB*)") from exc
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        raise StimulatorPortError(f"CAN adapter: {in_use_message(port, 'port')} (one stimulator, one "
                                  f"program)") from exc
    return fd


class _BusListener(can.Listener):
    """Error frames and a dead receive thread (adapter unplugged) become faults."""

    def __init__(self, driver: "CanopenStimulator") -> None:
        self.driver = driver

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame:
            self.driver._fault("error_frame",
                               f"CAN error frames on {self.driver.spec.where}: the bus has errors (termination "
                               f"120 ohm at both ends, cable, bitrate {self.driver.spec.bitrate or 'virtual'}); "
                               f"stimulation stopped", KIND_CORRUPT)

    def on_error(self, exc: Exception) -> None:
        self.driver._port_gone = True
        self.driver._fault("adapter_gone",
                           f"CAN adapter {self.driver.spec.where} stopped working ({exc}): unplugged or powered "
                           f"off? The stimulator zeroes by itself within 100 ms without the host's heartbeat",
                           KIND_PORT_GONE)
        time.sleep(0.05)                  # python-can keeps calling recv on a dead port: do not spin

    def stop(self) -> None:
        pass


# -- the driver ---------------------------------------------------------------------------------------
class CanopenStimulator(Stimulator):
    """A stimulator node of the ALFS CANopen profile (see module docstring)."""

    limits: ClassVar[DeviceLimits] = _device_limits(P.eds_limits(), "ALFS CANopen stimulator (profile 1)")
    SAFE_PUBLIC: ClassVar[tuple[str, ...]] = ("node_status", "applied", "fault_at_open")   # read-outs, no I/O

    def __init__(self, spec: CanopenSpec, *, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self.spec = spec
        self.node_id = spec.node_id
        self._clock = clock
        self._od = P.load_od(spec.node_id)
        self._network = None
        self._node = None
        self._bus: can.BusABC | None = None
        self._producer: _Producer | None = None
        self._tx_lock = threading.Lock()            # one _write's frames and SYNC never interleave
        self._state_lock = threading.RLock()
        self._channels: tuple[int, ...] = ()
        self._pdos: tuple[int, ...] = ()
        self._frequency_hz = 0.0
        self._counter = 0
        self._generation = 0                        # bumped by stop(): an in-flight _write must not re-enable
        self._open = False
        self._stopped = True                        # sticky: stop() or a device fault; cleared by open/_reenable
        self._stop_reason = "not open"
        self._port_gone = False
        self._faults_seen: set[str] = set()
        self._fault_msg: str | None = None
        self._fault_queue: queue.SimpleQueue = queue.SimpleQueue()
        self._fault_thread: threading.Thread | None = None
        self._t_node_hb: float | None = None
        self._node_state: int | None = None
        self._hb_event = threading.Event()
        self._status_event = threading.Event()
        self._expect_operational = False
        self._bell_armed = False
        self._last_status: P.NodeStatus | None = None
        self._applied_currents_raw = [0] * P.N_CHANNELS
        self._applied_pws_raw = [0] * P.N_CHANNELS
        self._sent_counters: dict[int, float] = {}
        self._last_ack_host_s: float | None = None
        self.stale_syncs = 0                        # SYNCs at which the node had no fresh setpoint
        self.fault_at_open: str | None = None       # a node fault latched from before, left for the operator

    # -- public, always safe -------------------------------------------------------------------------
    def open(self, frequency_hz: float, channels: Sequence[int], timeout_s: float = 2.0) -> None:
        """Connect, check the node, configure the SYNC period and heartbeats, enable with all channels zero.

        A fault the node has latched from before is reset only when the previous host's leaving caused
        it (`AUTO_RESET_FAULTS`). Any other (an electrode or output-stage fault, ...) stays latched: the
        driver opens stopped, `status().fault` says what the node found and what to do, non-zero
        setpoints are refused with that message (the governor's fault), and the operator's re-arm
        (`_reenable`) resets it.
        """
        self._open_node(frequency_hz, channels, timeout_s, reset_any_fault=False)

    def _open_node(self, frequency_hz: float, channels: Sequence[int], timeout_s: float,
                   reset_any_fault: bool) -> None:
        if self._open:
            raise StimulatorError(f"CANopen stimulator node {self.node_id} on {self.spec.where} is already open")
        lo_f, hi_f = self.limits.frequency_hz
        if not (math.isfinite(frequency_hz) and lo_f <= frequency_hz <= hi_f):
            raise ConfigError(f"frequency {frequency_hz} Hz outside the CANopen stimulator's {lo_f}-{hi_f} Hz "
                              f"(SYNC period must stay below the node's 100 ms SYNC timeout)")
        chans = tuple(sorted(set(int(c) for c in channels)))
        if not chans or len(chans) != len(list(channels)) or chans[0] < 1 or chans[-1] > self.limits.n_channels:
            raise ConfigError(f"channels {list(channels)}: expected distinct channels 1-{self.limits.n_channels}")
        self._channels = chans
        self._pdos = tuple(sorted({P.rpdo_of_channel(c) for c in chans}))
        self._frequency_hz = float(frequency_hz)
        self._faults_seen.clear()
        self._fault_msg = None
        self._port_gone = False
        self._generation += 1
        self.fault_at_open = None
        try:
            self._connect()
            latched = self._configure(timeout_s, reset_any_fault)
        except BaseException:
            self._teardown()
            raise
        self._open = True
        self._bell_armed = True
        if latched is not None:
            with self._state_lock:
                self._stopped, self._stop_reason = True, latched
                self._fault_msg = latched
            self.fault_at_open = latched
            log.error("%s", latched)
            return
        with self._state_lock:
            self._stopped = False
        log.info("CANopen stimulator node %d on %s open: %.1f Hz, channels %s",
                 self.node_id, self.spec.where, frequency_hz, list(chans))

    def stop(self) -> None:
        """Zero setpoints, then NMT stop: the node zeroes at once. Sticky (see module docstring).

        Never raises; safe to call twice and from any thread; does not wait for a `_write` in progress
        (at most `SEND_TIMEOUT_S` per frame on a stalled adapter).
        """
        with self._state_lock:
            self._generation += 1
            self._expect_operational = False
            if not self._stopped:
                self._stopped, self._stop_reason = True, "stop()"
            self._forget_applied()                       # NMT stop zeroes the node; no TPDO says so
        network = self._network
        if network is None:
            return
        locked = self._tx_lock.acquire(timeout=0.02)     # keep a burst whole if we can; never wait long
        try:
            if self._pdos:
                self._counter = (self._counter + 1) & 0xFF
                zero = P.encode_rpdo(self._counter, (0, 0), (0, 0))
                for pdo in self._pdos:
                    network.send_message(P.cob_rpdo(pdo, self.node_id), zero)
            network.send_message(P.COB_NMT, bytes([P.NMT_STOP, self.node_id]))
        except Exception as exc:                         # stop must never raise
            log.error("CANopen stimulator node %d: stop could not be sent (%s); the node zeroes by itself "
                      "within 100 ms once the host heartbeat stops", self.node_id, exc)
        finally:
            if locked:
                self._tx_lock.release()

    def status(self) -> StimulatorStatus:
        return StimulatorStatus(open=self._open, stimulating=any(self._applied_currents_raw),
                                last_ack_host_s=self._last_ack_host_s, fault=self._fault_msg)

    def close(self) -> None:
        """`stop`, then stop SYNC and heartbeat and release the bus. Safe to call twice."""
        self.stop()
        self._open = False
        self._teardown()

    def _forget_applied(self) -> None:
        self._applied_currents_raw = [0] * P.N_CHANNELS
        self._applied_pws_raw = [0] * P.N_CHANNELS

    def node_status(self) -> P.NodeStatus | None:
        """The node's last TPDO1 (statusword, fault code, alive counters used at the last SYNC)."""
        return self._last_status

    def applied(self) -> tuple[Setpoint, ...]:
        """What the node delivered at the last SYNC, per configured channel (its TPDO2-4)."""
        return tuple(Setpoint(c, P.raw_to_current_ma(self._applied_currents_raw[c - 1]),
                              P.raw_to_pulse_width_us(self._applied_pws_raw[c - 1])) for c in self._channels)

    # -- the governor's road -------------------------------------------------------------------------
    def _write(self, setpoints: Sequence[Setpoint]) -> WriteAck:
        network = self._network
        if not self._open or network is None:
            raise StimulatorError(f"CANopen stimulator node {self.node_id} on {self.spec.where} is not open")
        raw = self._encode(setpoints)
        nonzero = any(i for i, _ in raw.values())
        with self._state_lock:
            if nonzero and self._stopped:
                if self.fault_at_open is not None and self._stop_reason == self.fault_at_open:
                    raise StimulatorStoppedError(self.fault_at_open)     # says why and what to do
                raise StimulatorStoppedError(
                    f"CANopen stimulator node {self.node_id} on {self.spec.where} is stopped ({self._stop_reason}): "
                    f"non-zero setpoint refused until it is re-enabled (the operator re-arms)")
            gen = self._generation
        with self._tx_lock:
            if nonzero and gen != self._generation:
                raise StimulatorStoppedError(f"CANopen stimulator node {self.node_id}: stopped while writing; "
                                             f"setpoint not sent")
            self._counter = (self._counter + 1) & 0xFF
            counter = self._counter
            try:
                for pdo in self._pdos:
                    a, b = P.channels_of_rpdo(pdo)
                    network.send_message(P.cob_rpdo(pdo, self.node_id),
                                         P.encode_rpdo(counter, raw.get(a, (0, 0)), raw.get(b, (0, 0))))
            except (can.CanError, OSError, RuntimeError) as exc:
                message = (f"CAN adapter {self.spec.where}: cannot send the setpoint to node {self.node_id} "
                           f"({exc}); the node zeroes by itself within 100 ms")
                self._port_gone = True
                self._fault("send_failed", message, KIND_PORT_GONE)
                raise StimulatorPortError(message) from exc
            t = self._clock()
            self._sent_counters[counter] = t
        return WriteAck(t_host_s=t, setpoints=tuple(
            Setpoint(c, P.raw_to_current_ma(raw[c][0]), P.raw_to_pulse_width_us(raw[c][1])) for c in self._channels))

    def _encode(self, setpoints: Sequence[Setpoint]) -> dict[int, tuple[int, int]]:
        """Check and quantise (down) one update; zeros and StimulatorError on anything the node would refuse."""
        raw: dict[int, tuple[int, int]] = {c: (0, 0) for c in self._channels}
        lim = self.limits
        for sp in setpoints:
            problem = None
            if sp.channel not in raw:
                problem = f"channel {sp.channel} is not configured (configured: {list(self._channels)})"
            elif not (math.isfinite(sp.current_ma) and math.isfinite(sp.pulse_width_us)):
                problem = f"channel {sp.channel}: non-finite setpoint {sp.current_ma} mA / {sp.pulse_width_us} us"
            elif not 0.0 <= sp.current_ma <= lim.current_ma[1]:
                problem = (f"channel {sp.channel}: {sp.current_ma} mA outside the device's "
                           f"0-{lim.current_ma[1]} mA")
            elif sp.current_ma > 0 and not lim.pulse_width_us[0] <= sp.pulse_width_us <= lim.pulse_width_us[1]:
                problem = (f"channel {sp.channel}: pulse width {sp.pulse_width_us} us outside the device's "
                           f"{lim.pulse_width_us[0]}-{lim.pulse_width_us[1]} us")
            elif not 0.0 <= sp.pulse_width_us <= 255 * P.PULSE_WIDTH_LSB_US:
                problem = f"channel {sp.channel}: pulse width {sp.pulse_width_us} us cannot be encoded"
            if problem:
                self._send_zero_quietly()
                raise StimulatorError(f"CANopen stimulator node {self.node_id}: refused setpoint, {problem}; "
                                      f"all channels set to zero")
            current_raw = P.current_to_raw(sp.current_ma)
            pw_raw = P.pulse_width_to_raw(sp.pulse_width_us)
            if current_raw and pw_raw * P.PULSE_WIDTH_LSB_US < lim.pulse_width_us[0]:
                pw_raw += 1                               # rounding down went below the minimum width
            raw[sp.channel] = (current_raw, pw_raw)
        return raw

    def _send_zero_quietly(self) -> None:
        network = self._network
        if network is None:
            return
        try:
            with self._tx_lock:
                self._counter = (self._counter + 1) & 0xFF
                zero = P.encode_rpdo(self._counter, (0, 0), (0, 0))
                for pdo in self._pdos:
                    network.send_message(P.cob_rpdo(pdo, self.node_id), zero)
        except Exception as exc:
            log.error("CANopen stimulator node %d: zero setpoint not sent: %s", self.node_id, exc)

    # -- connection and configuration ------------------------------------------------------------------
    def _connect(self) -> None:
        import canopen

        try:
            if self.spec.interface == "slcan":
                self._bus = _make_slcan_bus(self.spec.channel, self.spec.bitrate, self.spec.settle_s,
                                            self._on_error_reply, self._on_garbled)
            else:
                self._bus = can.Bus(interface="virtual", channel=self.spec.channel, receive_own_messages=False)
        except (can.CanError, OSError, ValueError) as exc:
            raise StimulatorPortError(f"cannot open the CAN adapter {self.spec.where}: {exc} "
                                      f"(is it plugged in? ls /dev/ttyACM* /dev/ttyUSB*)") from exc
        self._network = canopen.Network(self._bus)
        self._network.NOTIFIER_CYCLE = 0.05             # receive-thread poll: close() returns in 50 ms, not 1 s
        self._network.listeners.append(_BusListener(self))
        self._network.connect()
        node = canopen.RemoteNode(self.node_id, self._od)
        node.sdo.RESPONSE_TIMEOUT = 0.5                  # canopen's 0.3 s, with margin for a loaded host
        node.sdo.MAX_RETRIES = 2
        self._network.add_node(node)
        node.nmt.add_heartbeat_callback(self._on_node_heartbeat)
        node.emcy.add_callback(self._on_emcy)
        for pdo in range(1, P.N_RPDO + 1):
            self._network.subscribe(P.cob_tpdo(pdo, self.node_id), self._on_tpdo)
        self._node = node
        self._fault_thread = threading.Thread(target=self._dispatch_faults, name="alfs-canopen-faults",
                                              daemon=True)
        self._fault_thread.start()
        self._producer = _Producer(self)
        self._producer.start()

    def _sdo(self, what: str, fn):
        from canopen.sdo import SdoAbortedError, SdoCommunicationError
        try:
            return fn()
        except SdoAbortedError as exc:
            raise StimulatorNackError(f"CANopen stimulator node {self.node_id} on {self.spec.where} refused "
                                      f"{what}: {exc}") from exc
        except SdoCommunicationError as exc:
            raise StimulatorSilentError(f"CANopen stimulator node {self.node_id} on {self.spec.where} did not "
                                        f"answer {what} ({exc})") from exc
        except (can.CanError, OSError) as exc:
            raise StimulatorPortError(f"CAN adapter {self.spec.where}: {what} could not be sent ({exc})") from exc

    def _configure(self, timeout_s: float, reset_any_fault: bool = False) -> str | None:
        """Configure the node and enable it; or, when it has a fault latched that this program may not
        reset by itself (`AUTO_RESET_FAULTS`), leave it unstarted and return the operator's message."""
        node = self._node
        self._hb_event.clear()
        self._sdo("NMT enter pre-operational", lambda: self._nmt(P.NMT_ENTER_PRE_OPERATIONAL))
        if not self._hb_event.wait(timeout_s):
            raise StimulatorSilentError(
                f"no heartbeat from CANopen stimulator node {self.node_id} on {self.spec.where} within "
                f"{timeout_s:.1f} s: is the stimulator powered and connected, is node={self.node_id} its node-ID"
                + (f" and {self.spec.bitrate} bit/s its bitrate?" if self.spec.bitrate else "?"))
        product = self._sdo("reading 0x1018sub2 (product code)", lambda: node.sdo[P.IDX_IDENTITY][2].raw)
        revision = self._sdo("reading 0x1018sub3 (revision)", lambda: node.sdo[P.IDX_IDENTITY][3].raw)
        if product != P.PRODUCT_CODE or revision >> 16 != P.PROFILE_MAJOR:
            raise StimulatorError(
                f"node {self.node_id} on {self.spec.where} is not an ALFS profile {P.PROFILE_MAJOR} stimulator: "
                f"product code 0x{product:08X} revision 0x{revision:08X}, expected 0x{P.PRODUCT_CODE:08X} and "
                f"0x{P.PROFILE_MAJOR:04X}xxxx (check node={self.node_id})")
        raw = {s: self._sdo(f"reading 0x2200sub{s} (device limits)",
                            lambda s=s: node.sdo[P.IDX_DEVICE_LIMITS][s].raw) for s in range(1, 7)}
        self._apply_node_limits(P.ProfileLimits.from_raw(raw))
        if not self.limits.frequency_hz[0] <= self._frequency_hz <= self.limits.frequency_hz[1]:
            raise StimulatorError(f"node {self.node_id} accepts {self.limits.frequency_hz} Hz, not "
                                  f"{self._frequency_hz} Hz")
        period_us = int(round(1e6 / self._frequency_hz))
        consumer = (P.HOST_NODE_ID << 16) | P.HEARTBEAT_CONSUMER_MS
        for what, index, sub, value in (
                ("the producer heartbeat time 0x1017", P.IDX_PRODUCER_HEARTBEAT, None, P.NODE_HEARTBEAT_MS),
                ("the consumer heartbeat time 0x1016sub1", P.IDX_CONSUMER_HEARTBEAT, 1, consumer),
                ("the communication cycle period 0x1006", P.IDX_CYCLE_PERIOD, None, period_us)):
            obj = node.sdo[index] if sub is None else node.sdo[index][sub]
            self._sdo(f"writing {what} = {value}", lambda obj=obj, value=value: setattr(obj, "raw", value))
        previous = self._sdo("reading 0x2002 (fault code)", lambda: node.sdo[P.IDX_FAULT_CODE].raw)
        if previous and not reset_any_fault and previous not in AUTO_RESET_FAULTS:
            return (f"CANopen stimulator node {self.node_id} on {self.spec.where} has fault 0x{previous:04X} "
                    f"latched from before this program opened it: {P.describe_fault(previous)}. It stays "
                    f"latched and nothing is stimulated until the operator re-arms (in `alfs session`: a, "
                    f"after the check) or the stimulator is power-cycled")
        if previous:
            why = "the operator re-armed" if previous not in AUTO_RESET_FAULTS else "the previous host left"
            log.info("CANopen stimulator node %d had fault 0x%04X latched (%s); reset at open (%s)",
                     self.node_id, previous, P.describe_fault(previous), why)
        self._start_and_enable(self._generation, timeout_s)
        self._producer.set_sync(self._frequency_hz)
        self._wait_enabled_status(timeout_s)
        return None

    def _wait_enabled_status(self, timeout_s: float) -> None:
        """Wait for a TPDO1 that says ENABLED: SYNC reaches the node and its status comes back."""
        self._last_status = None
        self._status_event.clear()
        deadline = time.monotonic() + timeout_s
        while True:
            status = self._last_status
            if status is not None and status.enabled:
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise StimulatorSilentError(
                    f"CANopen stimulator node {self.node_id} on {self.spec.where} sends no enabled status after "
                    f"SYNC within {timeout_s:.1f} s (last status: {status})")
            self._status_event.wait(min(remaining, 0.05))
            self._status_event.clear()

    def _apply_node_limits(self, node_limits: P.ProfileLimits) -> None:
        self.__dict__.pop("limits", None)               # back to the profile's limits before comparing
        eds = P.eds_limits()
        wider = [name for name, node_v, eds_v, is_max in (
            ("channels", node_limits.n_channels, eds.n_channels, True),
            ("maximum current", node_limits.max_current_ma, eds.max_current_ma, True),
            ("minimum pulse width", node_limits.min_pulse_width_us, eds.min_pulse_width_us, False),
            ("maximum pulse width", node_limits.max_pulse_width_us, eds.max_pulse_width_us, True),
            ("minimum frequency", node_limits.min_frequency_hz, eds.min_frequency_hz, False),
            ("maximum frequency", node_limits.max_frequency_hz, eds.max_frequency_hz, True))
            if (node_v > eds_v if is_max else node_v < eds_v)]
        if wider:
            raise StimulatorError(f"node {self.node_id} on {self.spec.where} declares limits beyond profile "
                                  f"{P.PROFILE_MAJOR} ({', '.join(wider)}: {node_limits}); refusing it")
        if node_limits != eds:
            self.limits = _device_limits(node_limits, f"ALFS CANopen stimulator node {self.node_id}")
            log.warning("CANopen stimulator node %d has narrower limits than the profile: %s",
                        self.node_id, node_limits)
        if self._channels and self._channels[-1] > node_limits.n_channels:
            raise StimulatorError(f"node {self.node_id} has {node_limits.n_channels} channels; "
                                  f"channel {self._channels[-1]} requested")

    def _nmt(self, command: int) -> None:
        with self._tx_lock:
            self._network.send_message(P.COB_NMT, bytes([command, self.node_id]))

    def _start_and_enable(self, gen: int, timeout_s: float = 1.0) -> None:
        """NMT start, fault reset, enable; StimulatorStoppedError if stop() comes in between."""
        node = self._node

        def check():
            if gen != self._generation:
                raise StimulatorStoppedError(f"CANopen stimulator node {self.node_id}: stopped while enabling")
        with self._tx_lock:
            check()
            self._sdo("NMT start", lambda: self._network.send_message(P.COB_NMT, bytes([P.NMT_START, self.node_id])))
        cw = node.sdo[P.IDX_CONTROLWORD]
        self._sdo("the fault reset (controlword 0x0080)", lambda: setattr(cw, "raw", int(P.Control.FAULT_RESET)))
        check()
        self._sdo("enabling stimulation (controlword 0x0001)", lambda: setattr(cw, "raw", int(P.Control.ENABLE)))
        with self._state_lock:
            check()
            # only now: the node answered the SDO after the NMT start, so no older heartbeat is in flight
            self._expect_operational = True
            self._faults_seen.clear()

    def _reenable(self, frequency_hz: float, channels: Sequence[int], timeout_s: float = 2.0) -> None:
        """After `stop()` or a device fault (the operator re-armed): NMT start, fault reset, enable.

        The bus stays open; the node keeps its configuration. When the frequency or the channels
        change, or the adapter went away, this is `close()` + `open()`.
        """
        same = (self._open and self._network is not None and not self._port_gone
                and float(frequency_hz) == self._frequency_hz
                and tuple(sorted(set(int(c) for c in channels))) == self._channels)
        if not same:
            self.close()
            self._open_node(frequency_hz, channels, timeout_s, reset_any_fault=True)   # the operator re-armed
            return
        log.warning("CANopen stimulator node %d on %s: re-enabling (was stopped: %s)",
                    self.node_id, self.spec.where, self._stop_reason)
        with self._state_lock:
            gen = self._generation
        self._start_and_enable(gen, timeout_s)
        if not self._producer.sync_enabled:          # opened with a latched fault: SYNC starts now
            self._producer.set_sync(self._frequency_hz)
        self._wait_enabled_status(timeout_s)
        self.fault_at_open = None
        with self._state_lock:
            if gen != self._generation:
                raise StimulatorStoppedError(f"CANopen stimulator node {self.node_id}: stopped while enabling")
            self._stopped, self._stop_reason = False, ""
            self._fault_msg = None

    def _teardown(self) -> None:
        producer, self._producer = self._producer, None
        if producer is not None:
            producer.stop()
        network, self._network = self._network, None
        self._bell_armed = False
        if network is not None:
            try:
                network.disconnect()
            except Exception as exc:
                log.warning("CANopen stimulator node %d: closing %s: %s", self.node_id, self.spec.where, exc)
        self._node = None
        self._bus = None
        self._forget_applied()
        thread, self._fault_thread = self._fault_thread, None
        if thread is not None:
            self._fault_queue.put(None)
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)

    # -- what the node tells us ------------------------------------------------------------------------
    def _on_node_heartbeat(self, state: int) -> None:
        self._t_node_hb = self._clock()
        self._node_state = state
        self._hb_event.set()
        if state != P.NMT_STATE_OPERATIONAL:
            self._forget_applied()                       # outside OPERATIONAL the node does not pulse
        if self._expect_operational and self._open and state != P.NMT_STATE_OPERATIONAL:
            name = P.NMT_STATE_NAMES.get(state, f"0x{state:02X}")
            what = "rebooted (boot-up message)" if state == P.NMT_STATE_BOOTUP else f"left OPERATIONAL (now {name})"
            self._fault(f"nmt_state:{state}", f"CANopen stimulator node {self.node_id} on {self.spec.where} {what}: "
                                              f"it stops stimulating; check its power and its fault code, then re-arm",
                        KIND_ERROR)

    def _on_emcy(self, entry) -> None:
        if entry.code == P.EMCY_ERROR_RESET:
            log.info("CANopen stimulator node %d: EMCY error reset", self.node_id)
            return
        text = P.describe_emcy(entry.code, entry.register, entry.data)
        self._fault(f"emcy:{entry.code:04X}:{bytes(entry.data[:2]).hex()}",
                    f"CANopen stimulator node {self.node_id} on {self.spec.where}: {text}", KIND_ERROR)

    def _on_tpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        pdo = (can_id - 0x180 - self.node_id) // 0x100 + 1
        try:
            if pdo == 1:
                status = P.decode_tpdo1(data)
                self._last_status = status
                self._status_event.set()
                if status.statusword & P.Status.STALE_SETPOINT:
                    self.stale_syncs += 1
                if any(c in self._sent_counters for c in (status.applied_alive[p - 1] for p in self._pdos)):
                    self._last_ack_host_s = self._clock()
                if status.faulted and self._open:
                    self._fault(f"node_fault:{status.fault_code}",
                                f"CANopen stimulator node {self.node_id} on {self.spec.where} reports fault "
                                f"0x{status.fault_code:04X}: {P.describe_fault(status.fault_code)}", KIND_ERROR)
                if len(self._sent_counters) > 512:
                    for counter in sorted(self._sent_counters, key=self._sent_counters.get)[:256]:
                        del self._sent_counters[counter]
            elif pdo in (2, 3):
                values = P.TPDO_CURRENTS_STRUCT.unpack(bytes(data))
                self._applied_currents_raw[4 * (pdo - 2):4 * (pdo - 1)] = values
            elif pdo == 4:
                self._applied_pws_raw[:] = P.TPDO_PULSE_WIDTHS_STRUCT.unpack(bytes(data))
        except Exception as exc:                         # a malformed TPDO is a fault, not a crash
            self._fault("tpdo_malformed", f"CANopen stimulator node {self.node_id}: malformed TPDO{pdo} "
                                          f"({bytes(data).hex()}): {exc}; another device on its COB-IDs?",
                        KIND_CORRUPT)

    def _on_error_reply(self) -> None:
        if self._bell_armed:
            # not a garbled reply: a well-formed slcan error reply (BELL) to a frame the adapter could not
            # transmit, i.e. its CAN controller is bus-off (or closed): a wiring / termination / bitrate fault
            self._fault("adapter_error_reply",
                        f"CAN adapter {self.spec.where} is bus-off: it answered a frame with the slcan error "
                        f"reply (BELL), its CAN controller cannot transmit; check the CAN wiring, the termination "
                        f"and that the bitrate ({self.spec.bitrate} bit/s) is the node's; the stimulator zeroes "
                        f"by itself within 100 ms", KIND_ADAPTER)

    def _on_garbled(self, exc: Exception) -> None:
        if not self._bell_armed:                       # during open: the open's own error follows; say why
            log.warning("CAN adapter %s sent a line that is not slcan (%s), dropped", self.spec.where, exc)
        else:
            self._fault("adapter_garbled",
                        f"CAN adapter {self.spec.where} sent a line that is not slcan ({exc}): the USB link or "
                        f"the adapter is disturbed; check the cable, keep it away from the stimulation leads",
                        KIND_CORRUPT)

    def _check_node_heartbeat(self, now: float) -> None:
        if not self._open or not self._expect_operational:
            return
        t = self._t_node_hb
        if t is not None and now - t > P.NODE_HEARTBEAT_TIMEOUT_S:
            self._fault("node_heartbeat_lost",
                        f"CANopen stimulator node {self.node_id} on {self.spec.where}: no heartbeat for "
                        f"{(now - t) * 1000:.0f} ms (expected every {P.NODE_HEARTBEAT_MS} ms): the stimulator is off, "
                        f"disconnected or its CAN is bus-off; it stops by itself without the host's "
                        f"heartbeat. Check power and cable, then re-arm", KIND_SILENT)

    # -- fault reporting -------------------------------------------------------------------------------
    def _fault(self, key: str, message: str, kind: str) -> None:
        """A device fault: the driver is stopped (sticky), and the governor is told once per fault per
        enable, from the driver's own thread (so that it may call stop() or close() there)."""
        with self._state_lock:
            if key in self._faults_seen:
                return
            self._faults_seen.add(key)
            self._fault_msg = message
            if not self._stopped:
                self._stopped, self._stop_reason = True, message
        log.error("%s", message)
        self._fault_queue.put((message, kind))

    def _dispatch_faults(self) -> None:
        while True:
            item = self._fault_queue.get()
            if item is None:
                return
            message, kind = item
            try:
                self._report_fault(message, kind)
            except Exception:                            # the governor's handler must not kill the dispatcher
                log.exception("fault callback failed for: %s", message)


class _Producer:
    """The host's heartbeat (every 25 ms) and SYNC (at the stimulation frequency), from one thread.

    Neither frame carries a setpoint, so repeating them cannot repeat a stale setpoint; the node
    pulses only when `_write` has sent a new alive counter since the previous SYNC. The thread also
    checks the node's heartbeat. `heartbeat_enabled` / `sync_enabled` exist for fault-injection tests.
    """

    def __init__(self, driver: CanopenStimulator) -> None:
        self.driver = driver
        self.heartbeat_enabled = True
        self.sync_enabled = False
        self.sync_period_s: float | None = None
        self.late_syncs = 0
        self.heartbeats_sent = 0
        self.syncs_sent = 0
        self.max_heartbeat_gap_s = 0.0           # host overload shows here before the node faults
        self.max_sync_gap_s = 0.0
        self._last_hb_s: float | None = None
        self._last_sync_s: float | None = None
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread = threading.Thread(target=self._run, name="alfs-canopen-sync-hb", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def set_sync(self, frequency_hz: float) -> None:
        self.sync_period_s = 1.0 / frequency_hz
        self.sync_enabled = True
        self._wake.set()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def _send(self, cob_id: int, data: bytes) -> None:
        d = self.driver
        network = d._network
        if network is None:
            return
        try:
            with d._tx_lock:
                network.send_message(cob_id, data)
        except (can.CanError, OSError, RuntimeError) as exc:
            d._port_gone = True
            d._fault("producer_send_failed",
                     f"CAN adapter {d.spec.where}: cannot send {'SYNC' if cob_id == P.COB_SYNC else 'heartbeat'} "
                     f"({exc}); the stimulator zeroes by itself within 100 ms", KIND_PORT_GONE)

    def _run(self) -> None:
        clock = time.monotonic
        hb_period = P.HOST_HEARTBEAT_PERIOD_S
        next_hb = clock()
        next_sync: float | None = None
        hb_data = bytes([P.NMT_STATE_OPERATIONAL])
        while not self._stop.is_set():
            now = clock()
            if now >= next_hb:
                if self.heartbeat_enabled:
                    self._send(P.cob_heartbeat(P.HOST_NODE_ID), hb_data)
                    self.heartbeats_sent += 1
                    if self._last_hb_s is not None:
                        self.max_heartbeat_gap_s = max(self.max_heartbeat_gap_s, now - self._last_hb_s)
                    self._last_hb_s = now
                else:
                    self._last_hb_s = None               # a deliberate pause is not a gap
                next_hb += hb_period
                if next_hb <= now:
                    next_hb = now + hb_period
            if self.sync_enabled and self.sync_period_s:
                if next_sync is None:
                    next_sync = now
                if now >= next_sync:
                    self._send(P.COB_SYNC, b"")
                    self.syncs_sent += 1
                    if self._last_sync_s is not None:
                        self.max_sync_gap_s = max(self.max_sync_gap_s, now - self._last_sync_s)
                    self._last_sync_s = now
                    next_sync += self.sync_period_s
                    if next_sync <= now:                 # fell behind by a whole period: do not burst
                        self.late_syncs += 1
                        next_sync = now + self.sync_period_s
            else:
                next_sync = None
            self.driver._check_node_heartbeat(now)
            due = [next_hb, now + 0.005] + ([next_sync] if next_sync is not None else [])
            self._wake.wait(max(0.0, min(due) - clock()))
            self._wake.clear()


def _factory(rest: str) -> CanopenStimulator:
    return CanopenStimulator(parse_spec(rest))


register("canopen", _factory)
