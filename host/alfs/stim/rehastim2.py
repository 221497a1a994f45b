"""RehaStim2 (Hasomed, ScienceMode2) through the real `pysciencemode` client (spec ``rehastim2:/dev/ttyUSB0``).

pysciencemode 1.1.5 does the protocol: packets, the serial port (460800 baud 8E1), the channel list
mode. This driver adds what a medical use needs and the library does not do (docs/stimulation.md,
"RehaStim2 driver"):

- time limits: the client's constructor waits forever for the device's Init packet, and every call
  waits forever for an ack in a busy loop. The port object the client reads is wrapped
  (`_GuardedPort`): its ``inWaiting`` sleeps on the file descriptor instead of spinning, and raises
  `StimulatorSilentError` naming the port once the current deadline passes (the connection timeout
  for the constructor, the device's maximum response time for each command);
- ack checking: the client ignores what the device answers; here every reply is checked (checksum and
  length with crccheck, result code, matched to the command by its echoed packet number), and
  StimulationError or a new Init (the device lost the connection) become faults;
- keep-alive: the client's own watchdog thread looks every 0.8 s and sends only after 0.8 s of
  silence, so an idle host can stay silent for up to 1.6 s, longer than the device's 1.2 s
  WatchdogTimeout (seen on the simulated device). This driver sends Watchdog whenever nothing was
  sent for `KEEPALIVE_S`;
- a stop that cannot be blocked, and is confirmed: `stop()` closes a gate in the port wrapper (only
  Watchdog and StopChannelListMode pass afterwards, until `open()`), writes a zero update and
  StopChannelListMode straight to the port from whatever thread calls it, then awaits their acks
  (within the reply timeout, sending them again up to `STOP_ATTEMPTS` times while the device refuses
  them). Unconfirmed, the driver sends the device nothing more (its own watchdog stops it 1.2 s after
  the last packet) and reports a `stop_unconfirmed` fault: press the device's stop NOW;
- the client's reply-comparison thread (useful with a MOTOmed or ``show_log`` only) is not started: it
  wakes every 5 ms for the life of the connection and prints to stdout.
"""
from __future__ import annotations

import errno
import logging
import os
import select
import termios
import threading
import time
from typing import Sequence

import crccheck
import serial

from alfs.errors import (ConfigError, StimulatorCorruptError, StimulatorError, StimulatorNackError,
                         StimulatorPortError, StimulatorSilentError, StimulatorStoppedError)
from alfs.stim.stimulator import DeviceLimits, Setpoint, Stimulator, StimulatorStatus, WriteAck, register

log = logging.getLogger(__name__)

REHASTIM2_LIMITS = DeviceLimits(name="RehaStim2", n_channels=8, current_ma=(0.0, 130.0),
                                pulse_width_us=(20.0, 500.0), frequency_hz=(1.0, 50.0), current_step_ma=1.0,
                                pulse_width_step_us=1.0)
"""ScienceMode2 description v1.24, Table 1 and 4.3: 0-130 mA, pulse width 0-500 µs (below 20 µs the
device makes 20 µs, so 20 is the smallest width it really delivers), 1-50 Hz with 8 channels; the
protocol carries whole mA and µs."""

MAX_RESPONSE_S = 0.1
"""MaxResponseTime of the description (Table 7): the device answers within 100 ms (average < 20 ms)."""
LINE_BYTE_S = 11 / 460800
"""One byte on the line at 460800 baud 8E1 (start, 8 data, parity, stop): 23.9 us."""
USB_LATENCY_S = 0.016
"""A USB-serial adapter hands a short reply to the host after its latency timer (FTDI's default: 16 ms)."""
DEFAULT_ACK_TIMEOUT_S = 0.06
"""The reply timeout: the device's average answer time (< 20 ms, description Table 7) + the USB-serial
latency (16 ms) + the line (the longest update, 8 channels, at most 80 bytes stuffed, and its 9-13 byte ack:
< 2.3 ms) = 38 ms, with 22 ms for the host's and the adapter's scheduling. A device that answers later than
60 ms but within its MaxResponseTime (100 ms) is called silent: a false fault, on the safe side (zero; the
operator re-arms), and `ack_ms` lengthens it at the cost of the time to zero on a real silence (timeout + a
few ms: over the 100 ms budget from ~95 ms). With 150 ms (MaxResponseTime + 50 ms) a silent device was
zeroed ~155 ms after its silence (fault campaign, stim_silence): over the budget every time."""
WATCHDOG_TIMEOUT_S = 1.2
"""The device stops stimulating when no valid packet arrives for 1.2 s (description, Table 7)."""
KEEPALIVE_S = 0.4
"""This driver sends Watchdog after 0.4 s without any packet: three chances within the device's 1.2 s."""

STOP_ATTEMPTS = 3
"""`stop()` sends the zero and StopChannelListMode up to 3 times while the device refuses them (each refusal
is answered at once; a missing ack is waited for until the reply timeout, without resending)."""

_STUFF, _KEY, _START, _STOP = 0x81, 0x55, 0xF0, 0x0F
_CMD = {"Init": 1, "InitAck": 2, "UnknownCommand": 3, "Watchdog": 4, "InitChannelListMode": 30,
        "InitChannelListModeAck": 31, "StartChannelListMode": 32, "StartChannelListModeAck": 33,
        "StopChannelListMode": 34, "StopChannelListModeAck": 35, "StimulationError": 38}
_RESULTS = {0: "ok", -1: "transfer error", -2: "parameter error", -3: "wrong mode error", -8: "busy error"}
_STIM_ERRORS = {-1: "emergency switch activated or not connected", -2: "electrode error",
                -3: "stimulation module error"}
_ALWAYS_ALLOWED = (_CMD["Watchdog"], _CMD["StopChannelListMode"], _CMD["InitAck"])


def _signed(b: int) -> int:
    return b - 256 if b >= 128 else b


def _unstuff(data: bytes) -> bytes:
    out = bytearray()
    it = iter(data)
    for b in it:
        out.append((next(it, 0) ^ _KEY) if b == _STUFF else b)
    return bytes(out)


def _outgoing_header(packet: bytes) -> tuple[int, int] | None:
    """(packet number, command) of a packet pysciencemode built (its header bytes are XOR-ed, never escaped)."""
    if len(packet) < 8 or packet[0] != _START:
        return None
    number, command = packet[5], packet[6]
    if command == 0x5F:        # GetStimulationMode (0x0A) as pysciencemode sends it
        command = 0x0A
    return number, command


def _check_reply(packet: bytes) -> tuple[bool, str]:
    """Checksum and length of one reply, as the description defines them (crccheck's CRC-8)."""
    if len(packet) < 8 or packet[1] != _STUFF or packet[3] != _STUFF:
        return False, "not a ScienceMode2 packet"
    payload = packet[5:-1]
    if packet[4] ^ _KEY != len(payload):
        return False, f"length {packet[4] ^ _KEY} but {len(payload)} bytes"
    if packet[2] ^ _KEY != crccheck.crc.Crc8.calc(payload):
        return False, "checksum mismatch"
    return True, ""


class _GuardedPort:
    """What pysciencemode sees as its serial port: the real one with deadlines, a stop gate and a tap."""

    def __init__(self, raw: serial.Serial, driver: "RehaStim2"):
        self.raw = raw
        self.driver = driver

    # the methods pysciencemode calls
    def inWaiting(self) -> int:
        d = self.driver
        try:
            n = self.raw.in_waiting
            if n:
                return n
            deadline = d._deadline
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                raise StimulatorSilentError(d._deadline_message())
            wait = 0.002 if deadline is None else min(0.002, max(0.0, deadline - now))
            select.select([self.raw.fileno()], [], [], wait)   # sleep instead of pysciencemode's busy loop
            return self.raw.in_waiting
        except StimulatorError:
            raise
        except (OSError, serial.SerialException, TypeError, ValueError) as exc:
            raise d._port_gone(exc) from exc

    def read(self, n: int = 1) -> bytes:
        try:
            return self.raw.read(n) if n else b""
        except (OSError, serial.SerialException, TypeError) as exc:
            raise self.driver._port_gone(exc) from exc

    def write(self, data: bytes) -> int:
        # Every caller holds pysciencemode's port lock (its send_generic_packet, the keep-alive), and so does
        # stop() while it writes the zeros: a packet that passed the gate before stop() closed it is on the
        # wire before the zeros, never after them.
        d = self.driver
        header = _outgoing_header(bytes(data))
        with d._gate_lock:
            if d._starved:
                # the stop was not confirmed: the device must starve so that its own watchdog stops it. A
                # keep-alive (pysciencemode's thread or ours) is dropped silently, anything else refused.
                if header is not None and header[1] == _CMD["Watchdog"]:
                    return len(data)
                raise StimulatorStoppedError(f"RehaStim2 on {d.port_name}: stop unconfirmed, nothing is sent to "
                                             f"the device until it is opened again")
            if d._stopped and (header is None or header[1] not in _ALWAYS_ALLOWED):
                raise StimulatorStoppedError(f"RehaStim2 on {d.port_name}: stopped; open it again before "
                                             f"sending commands")
            if header is not None:
                d._sent[header[1]] = header[0]
        return self._write_raw(data)

    def _write_raw(self, data: bytes) -> int:
        try:
            n = self.raw.write(data)
        except (OSError, serial.SerialException, TypeError) as exc:
            if threading.current_thread().name.endswith("(_watchdog)"):
                # pysciencemode's keep-alive thread: it would die with a traceback; the fault is reported
                if not isinstance(exc, serial.SerialTimeoutException):
                    self.driver._port_gone(exc)
                return 0
            raise self._mapped(exc) from exc
        self.driver._last_tx = time.monotonic()
        return n

    def _mapped(self, exc: BaseException) -> Exception:
        if isinstance(exc, serial.SerialTimeoutException):
            return StimulatorSilentError(f"RehaStim2 on {self.driver.port_name}: the port does not take data "
                                         f"(write timed out)")
        return self.driver._port_gone(exc)

    def close(self) -> None:
        try:
            self.raw.close()
        except Exception:  # noqa: BLE001
            pass

    def __getattr__(self, name):
        return getattr(self.raw, name)


class _ExclusiveSerial:
    """What pysciencemode's module sees as ``serial``: pyserial itself, except that `Serial` opens the
    port exclusively (pyserial's ``exclusive=True``: ``flock(LOCK_EX | LOCK_NB)`` right after the
    ``open`` and before any line setting or flush, so a second alfs is refused before it can disturb
    the first one's bytes). pysciencemode 1.1.5 opens its port with a plain ``serial.Serial(port,
    460800, ...)`` in its constructor and takes no port object; a test checks it still goes through
    here."""

    def __init__(self, module):
        self._module = module

    def Serial(self, *args, **kwargs):  # noqa: N802 - pyserial's name
        kwargs.setdefault("exclusive", True)
        return self._module.Serial(*args, **kwargs)

    def __getattr__(self, name):
        return getattr(self._module, name)


def _client_class():
    """pysciencemode's Rehastim2 with the port opened exclusively and wrapped, the replies tapped
    (made on first use)."""
    global _Client
    if _Client is not None:
        return _Client
    import pysciencemode.sciencemode as _sciencemode
    from pysciencemode import Rehastim2

    if not isinstance(_sciencemode.serial, _ExclusiveSerial):
        _sciencemode.serial = _ExclusiveSerial(_sciencemode.serial)

    class Client(Rehastim2):
        @property
        def port(self):
            return self.__dict__["_alfs_port"]

        @port.setter
        def port(self, raw):
            self.__dict__["_alfs_port"] = raw if isinstance(raw, _GuardedPort) else _GuardedPort(
                raw, self.__dict__["_alfs_driver"])

        def _read_packet(self):
            packets = super()._read_packet()
            self.__dict__["_alfs_driver"]._tap(packets or [])
            return packets

        def _start_thread_catch_ack(self):
            # Without a MOTOmed this thread only compares lists that show_log fills; it wakes every 5 ms
            # for the life of the connection and prints to stdout. Not started (docs/stimulation.md).
            pass

    _Client = Client
    return _Client


_Client = None


class RehaStim2(Stimulator):
    """RehaStim2 on a serial port (module docstring). `port` is the device path (``/dev/ttyUSB0``)."""

    limits = REHASTIM2_LIMITS
    SAFE_PUBLIC = ("port_name", "ack_timeout_s", "write_timeout_s", "interval_ms", "max_write_s")
    #: Continuous channel list mode applies the last update at every pulse until the next one; the
    #: keep-alive feeds the device's watchdog. An unchanged update is repeated every 0.2 s (at least 5 a
    #: second, so a device that stops answering is still found within 0.2 s + the ack timeout) instead of at
    #: every tick: ~80 pysciencemode round trips a second cost the session ~1.5 % of a core for nothing.
    hold_s = 0.2

    def __init__(self, port: str, *, ack_timeout_s: float = DEFAULT_ACK_TIMEOUT_S, write_timeout_s: float = 0.05):
        super().__init__()
        if not port:
            raise ConfigError("--stimulator rehastim2: give the port, e.g. rehastim2:/dev/ttyUSB0")
        self.port_name = port
        if not 0.05 <= ack_timeout_s <= 2.0:
            raise ConfigError(f"RehaStim2: ack timeout {ack_timeout_s * 1000:g} ms outside 50-2000 ms")
        self.ack_timeout_s = float(ack_timeout_s)
        self.write_timeout_s = float(write_timeout_s)
        self.max_write_s = self.ack_timeout_s + 2 * self.write_timeout_s
        self._client = None
        self._deadline: float | None = None
        self._deadline_what = ""
        self._gate_lock = threading.Lock()
        self._call_lock = threading.Lock()      # one pysciencemode call at a time (they read the port)
        self._stopped = True
        self._starved = False                   # stop unconfirmed: nothing at all is sent until open()
        self._stop_wait: dict[tuple[int, int], str] = {}      # (ack command, packet number) -> ack name
        self._stop_results: dict[str, int | str] = {}    # ack name -> result, or why it was garbled
        self._sent: dict[int, int] = {}         # command -> packet number of its last sending
        self._replies: list[bytes] = []
        self._unmatched: list[bytes] = []       # checked replies no _expect has claimed yet (newest 32)
        self._replies_lock = threading.Lock()
        self._needs_connect = False
        self._channels: tuple[int, ...] = ()
        self._last_tx = 0.0
        self._last_ack_s: float | None = None
        self._fault: str | None = None
        self._gone = False
        self._output_nonzero = False
        self._keepalive: threading.Thread | None = None
        self._keepalive_stop = threading.Event()
        self.interval_ms: float | None = None

    # -- helpers ------------------------------------------------------------------------------------------
    def _deadline_message(self) -> str:
        return f"RehaStim2 on {self.port_name}: {self._deadline_what}"

    def _open_failure(self, exc: BaseException) -> str:
        """What went wrong opening the port, and what to check (not only "is it switched on")."""
        from alfs.link.ports import describe_available, in_use_message, is_lock_conflict

        port = self.port_name
        code = getattr(exc, "errno", None)
        if code is None and isinstance(exc, termios.error) and exc.args and isinstance(exc.args[0], int):
            code = exc.args[0]
        head = f"RehaStim2: cannot open {port}"
        if is_lock_conflict(exc):
            return f"RehaStim2: {in_use_message(port, 'port')} (one stimulator, one program)"
        if code is None and "could not configure port" in str(exc).lower():
            code = errno.ENOTTY                  # pyserial's tcgetattr failure: not a terminal
        if code == errno.ENOENT or not os.path.exists(port):
            return (f"{head}: no such port; {describe_available()}. Is the RehaStim2's USB cable plugged in "
                    f"and the device on (its USB-serial port appears only then)?")
        if code in (errno.EACCES, errno.EPERM):
            return (f"{head}: permission denied; add yourself to the group that owns it "
                    f"(`ls -l {port}`; usually `sudo usermod -aG dialout $USER`, then log in again)")
        if code in (errno.EINVAL, errno.ENOTTY, errno.EIO):
            return (f"{head}: it refused the RehaStim2's line settings (460800 baud, 8E1): {exc}. Is {port} a "
                    f"serial port, and the RehaStim2's (the sensor's or another device's port?)")
        return f"{head}: {exc}; {describe_available()}"

    def _port_gone(self, exc: BaseException) -> StimulatorPortError:
        msg = f"RehaStim2 on {self.port_name}: the port is gone ({exc}); is the USB cable in and the device on?"
        if not self._gone:
            self._gone = True
            self._fault = msg
            # reported from a thread of its own: the caller may hold the port's locks, and the governor's
            # answer to a fault is to call stop(), which takes them
            threading.Thread(target=self._report_fault, args=(msg, "port_gone"), name="rehastim2-port-gone",
                             daemon=True).start()
        return StimulatorPortError(msg)

    def _tap(self, packets) -> None:
        with self._replies_lock:
            for p in packets:
                p = bytes(p)
                self._replies.append(p)
                if self._stop_wait and len(p) > 8 and (p[6], p[5]) in self._stop_wait:
                    # a garbled ack confirms nothing, but it was answered: the stop is sent again at once
                    ok, why = _check_reply(p)
                    self._stop_results[self._stop_wait[(p[6], p[5])]] = _signed(p[7]) if ok else f"garbled ({why})"

    def _take_replies(self) -> list[bytes]:
        with self._replies_lock:
            out, self._replies = self._replies, []
        return out

    def _async(self, packet: bytes) -> StimulatorError | None:
        """A packet the device sends on its own: an error to raise/report, or None."""
        cmd = packet[6]
        if cmd == _CMD["StimulationError"]:
            code = _signed(packet[7]) if len(packet) > 8 else 0
            msg = (f"RehaStim2 on {self.port_name}: stimulation error {code} "
                   f"({_STIM_ERRORS.get(code, 'unknown')}); the device stopped")
            self._fault = msg
            return StimulatorError(msg)
        if cmd == _CMD["Init"]:
            msg = (f"RehaStim2 on {self.port_name}: the device restarted its connection (Init received): its "
                   f"watchdog lapsed or it was switched off and on; it is not stimulating")
            self._fault = msg
            self._needs_connect = True
            return StimulatorError(msg)
        if cmd == _CMD["UnknownCommand"]:
            return StimulatorNackError(f"RehaStim2 on {self.port_name}: the device did not know command "
                                       f"{packet[7] if len(packet) > 8 else '?'}")
        return None

    def _call(self, what: str, fn, *args, deadline: float | None = None, **kwargs):
        """Run one pysciencemode call under the response deadline, mapping its failures."""
        with self._call_lock:
            self._deadline = deadline if deadline is not None else time.monotonic() + self.ack_timeout_s
            self._deadline_what = f"no reply to {what} within {self.ack_timeout_s * 1000:.0f} ms"
            try:
                return fn(*args, **kwargs)
            except StimulatorError:
                raise
            except (OSError, serial.SerialException) as exc:
                raise self._port_gone(exc) from exc
            except (RuntimeError, ValueError, IndexError, TypeError) as exc:
                raise StimulatorError(f"RehaStim2 on {self.port_name}: {what} failed in pysciencemode: {exc}") \
                    from exc
            finally:
                self._deadline = None

    def _expect(self, what: str, ack: str, deadline: float | None = None) -> int:
        """The result of the ack to the last `what` sent, matched by its echoed packet number; other
        replies are checked too. Reads more (until `deadline`) if the ack has not arrived yet."""
        want_cmd = _CMD[ack]
        want_num = self._sent.get(_CMD[what])
        if deadline is None:
            deadline = time.monotonic() + self.ack_timeout_s
        while True:
            fresh = self._take_replies()
            for p in fresh:
                ok, why = _check_reply(p)
                if not ok:
                    raise StimulatorCorruptError(f"RehaStim2 on {self.port_name}: garbled reply to {what} ({why})")
                err = self._async(p)
                if err is not None:
                    raise err
            candidates, self._unmatched = self._unmatched + fresh, []
            for k, p in enumerate(candidates):
                if p[6] == want_cmd and (want_num is None or p[5] == want_num):
                    self._unmatched = (candidates[:k] + candidates[k + 1:])[-32:]
                    self._last_ack_s = time.monotonic()
                    return _signed(p[7]) if len(p) > 8 else 0
            self._unmatched = candidates[-32:]
            if time.monotonic() >= deadline:
                raise StimulatorSilentError(f"RehaStim2 on {self.port_name}: no {ack} within "
                                            f"{self.ack_timeout_s * 1000:.0f} ms")
            client = self._client
            self._call(what, client._read_packet, deadline=deadline)

    # -- public, always safe -----------------------------------------------------------------------------
    def open(self, frequency_hz: float, channels: Sequence[int], timeout_s: float = 2.0) -> None:
        lo, hi = self.limits.frequency_hz
        if not lo <= frequency_hz <= hi:
            raise ConfigError(f"RehaStim2: frequency {frequency_hz:g} Hz outside {lo:g}-{hi:g} Hz")
        chans = tuple(sorted(int(c) for c in channels))
        if not chans or len(set(chans)) != len(chans) or not all(1 <= c <= 8 for c in chans):
            raise ConfigError(f"RehaStim2: channels {list(channels)}: expected distinct channels 1-8")
        interval_ms = round(1000.0 / frequency_hz * 2.0) / 2.0     # the device counts in 0.5 ms
        if not 8.0 <= interval_ms <= 1025.0:
            raise ConfigError(f"RehaStim2: {frequency_hz:g} Hz is a stimulation interval of {interval_ms} ms, "
                              f"the device takes 8-1025 ms")
        if self._client is None or self._gone or self._needs_connect:
            self._connect(timeout_s)
        try:
            stop_result, result = self._init_channels(chans, interval_ms)
        except StimulatorSilentError:
            # the device may have dropped the connection (its watchdog) without us seeing its Init: reconnect
            log.warning("RehaStim2 on %s: no answer to the channel initialisation; reconnecting", self.port_name)
            self._connect(timeout_s)
            stop_result, result = self._init_channels(chans, interval_ms)
        if result != 0 or stop_result != 0:
            with self._gate_lock:
                self._stopped = True
            bad = result if result != 0 else stop_result
            raise StimulatorNackError(f"RehaStim2 on {self.port_name}: the device refused to initialise channels "
                                      f"{list(chans)} at {interval_ms} ms ({_RESULTS.get(bad, bad)})")
        self._channels = chans
        self.interval_ms = interval_ms
        self._fault = None
        self._output_nonzero = False
        log.info("RehaStim2 on %s: channels %s initialised, interval %.1f ms", self.port_name, list(chans),
                 interval_ms)

    def _init_channels(self, chans: tuple[int, ...], interval_ms: float) -> tuple[int, int]:
        from pysciencemode import Channel, Device, Modes
        zero = [Channel(mode=Modes.SINGLE, no_channel=c, amplitude=0, pulse_width=20, device_type=Device.Rehastim2)
                for c in chans]
        try:
            self._client.port.raw.reset_input_buffer()   # stale acks of an earlier stop
        except Exception:  # noqa: BLE001
            pass
        self._take_replies()
        self._unmatched = []
        with self._gate_lock:
            self._stopped = False
            self._starved = False
        try:
            self._call("InitChannelListMode", self._client.init_channel, stimulation_interval=interval_ms,
                       list_channels=zero, deadline=time.monotonic() + 2 * self.ack_timeout_s)   # two round trips
            return (self._expect("StopChannelListMode", "StopChannelListModeAck"),
                    self._expect("InitChannelListMode", "InitChannelListModeAck"))
        except StimulatorError:
            with self._gate_lock:
                self._stopped = True
            raise

    def _connect(self, timeout_s: float) -> None:
        self._close_client()
        self._needs_connect = False
        self._gone = False
        with self._gate_lock:
            self._starved = False       # a new connection: the InitAck must pass
        cls = _client_class()
        client = cls.__new__(cls)
        client.__dict__["_alfs_driver"] = self
        self._deadline = time.monotonic() + timeout_s
        self._deadline_what = (f"no Init packet from the device within {timeout_s:g} s: is it switched on and in "
                               f"ScienceMode, and is {self.port_name} its port?")
        try:
            cls.__init__(client, self.port_name)
        except (serial.SerialException, termios.error, OSError) as exc:
            raise StimulatorPortError(self._open_failure(exc)) from exc
        except BaseException:
            port = client.__dict__.get("_alfs_port")
            if port is not None:
                port.close()
            raise
        finally:
            self._deadline = None
        # a write must never block a stop: pyserial's write_timeout setter would re-run tcsetattr (which a pty
        # refuses at 460800 8E1 once open); the posix write reads this attribute, so set only that
        client.port.raw._write_timeout = self.write_timeout_s
        self._client = client
        self._take_replies()    # the Init packet(s)
        self._keepalive_stop.clear()
        self._keepalive = threading.Thread(target=self._keepalive_loop, name="rehastim2-keepalive", daemon=True)
        self._keepalive.start()
        log.info("RehaStim2 on %s: connected", self.port_name)

    def stop(self) -> None:
        """Zero and StopChannelListMode, confirmed (docs/stimulation.md, "Stop"). Never raises.

        The gate closes first (nothing but the stop passes from then on), the zero update and
        StopChannelListMode go straight to the port, then their acks are awaited (read here, or by the
        thread already reading) until `ack_timeout_s` has passed; a refusal is retried within that time.
        The output is confirmed off when either is acknowledged with result 0. If neither is, the driver
        stops feeding the device altogether (no keep-alive, the gate shut to everything until `open()`),
        so that the device's own watchdog ends the output `WATCHDOG_TIMEOUT_S` after the last packet, and
        it reports a `stop_unconfirmed` fault telling the operator to press the device's stop NOW.
        """
        with self._gate_lock:
            already, self._stopped = self._stopped, True
        client = self._client
        self._output_nonzero = False
        if client is None or self._gone or self._starved:
            return
        deadline = time.monotonic() + self.ack_timeout_s
        refused: list[str] = []
        try:
            with_zero = bool(self._channels) and not already   # once stopped: start mode, Stop suffices
            for attempt in range(1, STOP_ATTEMPTS + 1):
                numbers = self._send_stop_packets(client, with_zero)
                results = self._await_stop_acks(client, numbers, deadline)
                if any(r == 0 for r in results.values()):
                    log.info("RehaStim2 on %s: stop confirmed (%s)", self.port_name,
                             ", ".join(f"{k} {v}" for k, v in results.items()))
                    return
                refused += [f"{k}: {v if isinstance(v, str) else _RESULTS.get(v, v)}"
                            for k, v in results.items() if v is not None]
                if any(v is None for v in results.values()) or time.monotonic() >= deadline \
                        or attempt == STOP_ATTEMPTS:
                    break          # an ack missing at the deadline: no retry can be confirmed in time
                log.warning("RehaStim2 on %s: the device refused the stop (%s); sending it again",
                            self.port_name, "; ".join(refused[-2:]))
        except Exception as exc:  # noqa: BLE001 - stop never raises; the device's watchdog is the backstop
            log.error("RehaStim2 on %s: could not send the stop (%s)", self.port_name, exc)
            refused.append(f"could not send it ({exc})")
        self._starve(refused)

    def _send_stop_packets(self, client, with_zero: bool) -> dict[str, int]:
        """Write the zero update (if `with_zero`) and StopChannelListMode past the closed gate; their
        packet numbers by ack name."""
        from pysciencemode.utils import packet_construction
        count = client.packet_count
        zero = []
        for _ in self._channels:
            zero += [0, 0, 20, 0]           # single pulse, 20 us, 0 mA
        packets, numbers = [], {}
        if with_zero:
            packets.append(packet_construction(count, "StartChannelListMode", zero))
            numbers["StartChannelListModeAck"] = count
            count = (count + 1) % 256
        packets.append(packet_construction(count, "StopChannelListMode"))
        numbers["StopChannelListModeAck"] = count
        client.packet_count = (count + 1) % 256
        with self._replies_lock:
            self._stop_wait = {(_CMD[a], n): a for a, n in numbers.items()}
            self._stop_results = {}
        got = client.lock.acquire(timeout=0.05)   # pysciencemode's own port lock: no interleaved bytes
        try:
            for p in packets:
                client.port._write_raw(p)
        finally:
            if got:
                client.lock.release()
        return numbers

    def _await_stop_acks(self, client, numbers: dict[str, int], deadline: float) -> dict[str, int | str | None]:
        """The results of the stop packets' acks (None: not received by `deadline`; a str: garbled). Replies are read here
        when no other thread is reading; `_tap` sees every reply whoever reads it."""
        while True:
            with self._replies_lock:
                results = dict(self._stop_results)
            if len(results) == len(numbers) or any(v == 0 for v in results.values()):
                break
            now = time.monotonic()
            if now >= deadline:
                break
            if self._call_lock.acquire(timeout=min(0.005, deadline - now)):
                try:
                    self._deadline = min(deadline, time.monotonic() + 0.01)
                    self._deadline_what = "stop ack"
                    try:
                        client._read_packet()
                    except StimulatorSilentError:
                        pass
                    finally:
                        self._deadline = None
                finally:
                    self._call_lock.release()
        with self._replies_lock:
            self._stop_wait = {}
        return {a: results.get(a) for a in numbers}

    def _starve(self, refused: list[str]) -> None:
        """The stop was not confirmed: send nothing more until `open()`, so that the device's own
        watchdog stops it, and tell the operator."""
        with self._gate_lock:
            self._starved = True
        why = "; ".join(refused[-2:]) if refused else f"no ack within {self.ack_timeout_s * 1000:.0f} ms"
        msg = (f"RehaStim2 on {self.port_name}: the zero and StopChannelListMode were not confirmed ({why}); "
               f"the host sends it nothing more, so its own watchdog stops it within "
               f"{WATCHDOG_TIMEOUT_S:g} s: press its stop button or switch it off NOW")
        self._fault = msg
        log.critical(msg)
        self._report_fault(msg, "stop_unconfirmed")

    def status(self) -> StimulatorStatus:
        return StimulatorStatus(open=self._client is not None and not self._gone,
                                stimulating=not self._stopped and self._output_nonzero,
                                last_ack_host_s=self._last_ack_s, fault=self._fault)

    def close(self) -> None:
        self.stop()
        self._close_client()

    def _close_client(self) -> None:
        self._keepalive_stop.set()
        t = self._keepalive
        if t is not None and t is not threading.current_thread():
            t.join(timeout=1.0)
        self._keepalive = None
        client, self._client = self._client, None
        if client is None:
            return
        try:
            client.disconnect()      # ends pysciencemode's watchdog and reader threads (up to 0.8 s)
        except Exception:  # noqa: BLE001
            pass
        try:
            client.close_port()
        except Exception:  # noqa: BLE001
            pass

    # -- keep-alive and replies while idle ----------------------------------------------------------------
    def _keepalive_loop(self) -> None:
        while not self._keepalive_stop.wait(0.05):
            client = self._client
            if client is None or self._gone:
                continue
            try:
                if time.monotonic() - self._last_tx >= KEEPALIVE_S and not self._starved:
                    with client.lock:
                        client.port.write(client._packet_watchdog())
                self._poll_idle(client)
            except StimulatorError:
                pass     # already reported (port gone) or meaningless while stopped
            except Exception:  # noqa: BLE001
                log.exception("RehaStim2 keep-alive failed")

    def _poll_idle(self, client) -> None:
        """Read what the device sent on its own while no call is waiting (errors, Init after a lapse)."""
        if not self._call_lock.acquire(blocking=False):
            return
        try:
            if not client.port.raw.in_waiting:
                return
            self._deadline = time.monotonic() + 0.02
            self._deadline_what = "incomplete packet"
            try:
                client._read_packet()
            except StimulatorSilentError:
                return
            finally:
                self._deadline = None
        finally:
            self._call_lock.release()
        for p in self._take_replies():
            ok, why = _check_reply(p)
            err = None if not ok else self._async(p)
            if not ok:
                self._report_fault(f"RehaStim2 on {self.port_name}: garbled packet from the device ({why})",
                                   "stimulator_corrupt")
            elif err is not None:
                self._report_fault(str(err), "stimulator_nack" if isinstance(err, StimulatorNackError)
                                   else "stimulator_error")

    def _reenable(self, frequency_hz: float, channels: Sequence[int], timeout_s: float = 2.0) -> None:
        """`open()` re-initialises the channels of an open device (no reconnection)."""
        self.open(frequency_hz, channels, timeout_s)

    # -- the governor's road ------------------------------------------------------------------------------
    def _write(self, setpoints: Sequence[Setpoint]) -> WriteAck:
        client = self._client
        if client is None or self._gone:
            raise StimulatorPortError(f"RehaStim2 on {self.port_name}: not connected")
        sp = tuple(setpoints)
        if tuple(s.channel for s in sp) != self._channels:
            raise StimulatorError(f"RehaStim2: update for channels {[s.channel for s in sp]}, initialised "
                                  f"{list(self._channels)}")
        from pysciencemode import Channel, Device, Modes
        chans = []
        for s in sp:
            amp, pw = int(s.current_ma), int(s.pulse_width_us)
            if amp != s.current_ma or pw != s.pulse_width_us:
                raise StimulatorError(f"RehaStim2: channel {s.channel}: {s.current_ma} mA / {s.pulse_width_us} us is "
                                      f"not on the device's 1 mA / 1 us grid")
            chans.append(Channel(mode=Modes.SINGLE, no_channel=s.channel, amplitude=amp, pulse_width=max(pw, 20),
                                 device_type=Device.Rehastim2))
        deadline = time.monotonic() + self.ack_timeout_s
        self._call("StartChannelListMode", client.start_stimulation, upd_list_channels=chans, deadline=deadline)
        result = self._expect("StartChannelListMode", "StartChannelListModeAck", deadline)
        if result != 0:
            raise StimulatorNackError(f"RehaStim2 on {self.port_name}: update refused ({_RESULTS.get(result, result)})")
        self._output_nonzero = any(s.current_ma > 0 for s in sp)
        return WriteAck(self._last_ack_s or time.monotonic(), sp)


def _factory(rest: str) -> RehaStim2:
    """``PORT`` or ``PORT:ack_ms=N`` (the reply timeout, 50-2000 ms; default 60)."""
    if not rest or rest.startswith(":"):
        raise ConfigError(f"--stimulator 'rehastim2:{rest}': give the serial port, e.g. rehastim2:/dev/ttyUSB0")
    port, _, opts = rest.partition(":")
    kw = {}
    for opt in filter(None, opts.split(":")):
        key, _, value = opt.partition("=")
        if key != "ack_ms":
            raise ConfigError(f"--stimulator 'rehastim2:{rest}': unknown option {key!r} (known: ack_ms)")
        try:
            kw["ack_timeout_s"] = float(value) / 1000.0
        except ValueError:
            raise ConfigError(f"--stimulator 'rehastim2:{rest}': ack_ms={value!r} is not a number of ms") from None
    return RehaStim2(port, **kw)


register("rehastim2", _factory)
