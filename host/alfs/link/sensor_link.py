"""SensorLink: read the ALFS stream from a serial port, survive the port vanishing, send commands.

A background thread reads the port (``serial.serial_for_url``: ``/dev/rfcomm0``, ``COM3``, a
pty, ``loop://``, ``socket://127.0.0.1:PORT``), feeds a `Decoder`, maps device times to host
time with a `DeviceClock` and queues `Received` records for the caller, who iterates the link.

Reconnect policy (docs/host_link.md): a read error (the pty vanished; ``/dev/rfcomm0`` after a
Bluetooth drop, whose node stays but reads fail) or no byte at all for `stale_timeout_s` (the
device sends STATUS about once a second, so silence means a dead link) closes the port. It is
reopened with exponential backoff (`backoff_initial_s` doubling up to `backoff_max_s`), the
decoder drops the partial frame, and every gap is recorded as an `Outage` (host time without
data, reopen attempts, samples lost by seq per chip, device time spanned). With
`give_up_after_s` set, an outage longer than that ends the link with a LinkError.

On every (re)connection the link asks the device to identify itself (an IDENTIFY command;
repeated up to `identify_attempts` times, `identify_retry_s` apart, until an IDENTIFY frame
comes): the boot IDENTIFY is sent before anybody listens, and after a reconnect the device
may be another board or run other firmware. An IDENTIFY frame that directly follows a REPLY to
IDENTIFY is such an answer; any other IDENTIFY frame was sent at boot (the device rebooted:
the clock map and seq accounting restart).

The port is opened exclusively (pyserial ``exclusive=True``: an advisory ``flock`` on POSIX;
Windows opens COM ports exclusively anyway): a second program that also locks gets
"in use by another program" instead of bytes interleaved with ours.

A sustained run of well-formed frames of another protocol version (the decoder's
``foreign_version``, docs/protocol.md) ends the link with a ProtocolVersionError naming both
versions; a single corrupted header never does.

Threads: the reader thread owns the decoder, the clock, the counters and the identity; it
changes them only under one lock, and other threads read them through `snapshot()` (a
consistent copy) or `host_time_s()`, never field by field while the reader runs.
"""
from dataclasses import dataclass, field
import logging
import queue
import threading
import time

import serial

try:
    import termios
except ImportError:          # not POSIX: the reader reads as pyserial does
    termios = None

from alfs.errors import LinkError, ProtocolError, ProtocolVersionError
from alfs.link.clock import DeviceClock
from alfs.link.ports import PortInUseError, open_serial
from alfs.protocol import constants as C
from alfs.protocol.decoder import DEVICE_WIRE_LENGTH, MIN_DEVICE_WIRE_LENGTH, Decoder
from alfs.protocol.encode import encode_command
from alfs.protocol.frames import CommandFrame, IdentifyFrame, ReplyFrame, SampleFrame, StatusFrame

log = logging.getLogger(__name__)


def silent_port_error(snapshot: dict, waited_s: float, baudrate: int) -> LinkError | None:
    """The error for a port on which nothing valid arrived (a `SensorLink.snapshot`), or None if a frame did.

    Wrong port, wrong baud rate, the board off or unpaired, or another sketch on the Uno (not flashed
    with the ALFS firmware) all look the same from here: bytes that never decode, or none at all. The
    firmware sends a STATUS frame every second, so after `waited_s` >= ~1.5 s silence means one of
    those, never a chip fault (the per-chip flags travel in frames).

    Parameters
    ----------
    snapshot : dict
        `SensorLink.snapshot()` after waiting.
    waited_s : float
        How long the caller waited for a frame, s (named in the message).
    baudrate : int
        The UART rate the port was opened at, baud.
    """
    if snapshot["frames_from_device"]:
        return None
    port = snapshot["port"]
    if snapshot["bytes_read"] and snapshot["decoder"]["frames_ok"] == 0:
        what = f"{snapshot['bytes_read']} bytes but no valid frame: wrong baud rate, or another sketch on the board?"
    else:
        what = "no frame at all, not even the STATUS the firmware sends every second"
    return LinkError(f"nothing answered on {port} within {waited_s:g} s ({what}): is the sensor switched on "
                     f"(and paired, over Bluetooth), is {port} its port, does it run at {baudrate} baud "
                     f"(--baudrate), and is the ALFS firmware flashed (docs/bringup.md step 2)?")


@dataclass(frozen=True, slots=True)
class Received:
    """One frame with its times.

    Attributes
    ----------
    frame : SampleFrame | StatusFrame | IdentifyFrame | ReplyFrame | CommandFrame
    rx_host_s : float
        Host monotonic time (s) at which the read that completed the frame returned.
    t_host_s : float or None
        Host monotonic time (s) of the device event (``frame.t_us`` through the DeviceClock as
        it stood when the frame arrived: causal, so never after `rx_host_s`; for a better
        after-the-fact estimate call ``link.clock.to_host_s(t_us, rx_host_s)`` later), None
        for frames without a device time.
    t_device_us : int or None
        Unwrapped device time (µs since the device clock's origin), None without ``t_us``.
    connection : int
        Which opening of the port delivered the frame (1 = the first; +1 at each reconnect), so
        a consumer can tell the frames on either side of an outage apart.
    """

    frame: object
    rx_host_s: float
    t_host_s: float | None = None
    t_device_us: int | None = None
    connection: int = 1


@dataclass
class Outage:
    """One interruption of the link, from the last byte before it to the first byte after.

    Attributes
    ----------
    start_host_s, end_host_s : float
        Host monotonic times; `end_host_s` is None while the outage lasts.
    reason : str
        Why the port was closed.
    reopen_attempts : int
        Failed opening attempts during the outage.
    samples_lost : list of (int or None), length 2
        Per chip, samples missing by seq between the last sample before the outage and the
        first one after (u16 modular: exact for outages shorter than 65536 samples = 13 min
        at 80 Hz; see `device_gap_s` beyond). None until that chip's first sample after it.
    device_gap_s : list of (float or None), length 2
        Per chip, device time between those two samples, seconds.
    """

    start_host_s: float
    reason: str
    end_host_s: float | None = None
    reopen_attempts: int = 0
    samples_lost: list = field(default_factory=lambda: [None, None])
    device_gap_s: list = field(default_factory=lambda: [None, None])

    def duration_s(self, now_s: float) -> float:
        """Host time without data, seconds (up to `now_s` while it lasts)."""
        end = self.end_host_s if self.end_host_s is not None else now_s
        return max(0.0, end - self.start_host_s)


@dataclass
class LinkStats:
    """Counters of a SensorLink (decoder counters are in `SensorLink.decoder.stats`)."""

    opens: int = 0
    reconnects: int = 0
    open_failures: int = 0
    bytes_read: int = 0
    reads: int = 0                  # reads of the port by the reader thread (wake-ups)
    queue_overflows: int = 0
    unmatched_replies: int = 0
    commands_sent: int = 0
    frames_from_device: int = 0     # accepted frames other than COMMAND (which only an echo brings)
    outages: list = field(default_factory=list)

    @property
    def disconnects(self) -> int:
        """Times the port was lost."""
        return len(self.outages)

    def time_without_data_s(self, now_s: float) -> float:
        """Total host time spent in outages, seconds."""
        return sum(o.duration_s(now_s) for o in self.outages)

    def samples_lost_in_outages(self) -> list:
        """Per chip, samples lost by seq across outages (known ones only)."""
        return [sum(o.samples_lost[c] or 0 for o in self.outages) for c in range(C.N_CHIPS)]


class _Waiter:
    __slots__ = ("code", "event", "reply", "auto")

    def __init__(self, code, auto=False):
        self.code = code
        self.event = threading.Event()
        self.reply = None
        self.auto = auto   # sent by the link itself (IDENTIFY on connect): nobody waits for it


class SensorLink:
    """Reader of one ALFS on one port.

    Parameters
    ----------
    port : str
        Device path or pyserial URL (``/dev/rfcomm0``, ``COM3``, ``/dev/pts/4``, ``loop://``,
        ``socket://127.0.0.1:5000``).
    baudrate : int
        UART rate; the firmware uses 57600.
    stale_timeout_s : float
        No byte for this long while open counts as a dead link (reopen).
    backoff_initial_s, backoff_max_s : float
        Reopen retry delay: starts at the first, doubles up to the second.
    give_up_after_s : float or None
        End the link (LinkError) when an outage lasts longer; None retries for ever.
    queue_size : int
        Received frames held for the caller; when full the oldest is dropped and counted.
    clock : DeviceClock, optional
    time_fn : callable
        Host monotonic clock, seconds.
    read_timeout_s : float
        Timeout of one read call (sets how fast `close()` and staleness react).
    identify_on_connect : bool
        Ask IDENTIFY after every opening of the port (False: only tools that must not send
        anything, e.g. tests on ``loop://``, which echoes every byte).
    identify_retry_s : float
        Ask again after this long without an IDENTIFY frame, ...
    identify_attempts : int
        ... at most this many times per connection.
    exclusive : bool
        Lock the port against other programs (pyserial ``exclusive``).
    """

    def __init__(self, port: str, baudrate: int = C.DEFAULT_BAUDRATE, *, stale_timeout_s: float = 3.0,
                 backoff_initial_s: float = 0.05, backoff_max_s: float = 2.0,
                 give_up_after_s: float | None = None, queue_size: int = 100_000,
                 clock: DeviceClock | None = None, time_fn=time.monotonic,
                 read_timeout_s: float = 0.05, identify_on_connect: bool = True,
                 identify_retry_s: float = 1.0, identify_attempts: int = 3, exclusive: bool = True):
        self.port = port
        self.baudrate = int(baudrate)
        self.stale_timeout_s = float(stale_timeout_s)
        self.backoff_initial_s = float(backoff_initial_s)
        self.backoff_max_s = float(backoff_max_s)
        self.give_up_after_s = give_up_after_s
        self.read_timeout_s = float(read_timeout_s)
        self.decoder = Decoder()
        self.clock = clock if clock is not None else DeviceClock()
        self.stats = LinkStats()
        self.identify: IdentifyFrame | None = None
        self.status: StatusFrame | None = None
        self._time = time_fn
        self._q = queue.Queue(maxsize=queue_size)
        self._ser = None
        self._ser_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = None
        self._fatal = None
        self._waiters = {}
        self._waiters_lock = threading.Lock()
        self._next_token = 0
        self._outage = None
        self._awaiting = set()          # chips whose first sample after the outage is pending
        self._next_seq = [None, None]
        self._last_dev_us = [None, None]
        self._last_rx_s = None
        self._seen_versions = 0
        self._lock = threading.RLock()   # the reader's state: decoder, clock, stats, identity
        self.identify_on_connect = bool(identify_on_connect)
        self.identify_retry_s = float(identify_retry_s)
        self.identify_attempts = int(identify_attempts)
        self.exclusive = bool(exclusive)
        self._connection = 0             # openings of the port so far
        self._identified_connection = 0  # the connection in which the last IDENTIFY frame came
        self._identify_asked = 0         # IDENTIFY requests sent in this connection
        self._identify_next_s = None     # when to ask again (host time), None: not pending
        self._after_identify_reply = False
        self._last_sample_rx_s = None
        self._identified = threading.Event()   # an IDENTIFY came in the current connection
        self._vmin_port = self._vmin = self._vmin_attrs = None   # the reader's tty VMIN (`_read_some`)

    # -- lifecycle --------------------------------------------------------------------------
    def open(self) -> "SensorLink":
        """Open the port (exclusively), start the reader thread and ask the device to identify.

        Raises
        ------
        PortInUseError
            Another program holds the port (a `LinkError`).
        LinkError
            The port does not exist (the message lists the ports that do) or cannot be opened.
        """
        if self._thread is not None:
            return self
        ser = open_serial(self.port, self.baudrate, self.read_timeout_s, exclusive=self.exclusive)
        with self._lock:
            with self._ser_lock:
                self._ser = ser
            self.stats.opens += 1
            self._last_rx_s = self._time()
            self._connected_anew()
        log.info("opened %s at %d baud", self.port, self.baudrate)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"SensorLink({self.port})", daemon=True)
        self._thread.start()
        self._maybe_identify()
        return self

    def close(self) -> None:
        """Stop the reader thread and close the port (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._ser_lock:
            if self._ser is not None:
                try:
                    self._ser.close()
                except Exception:  # closing a vanished port can fail; nothing left to do
                    pass
                self._ser = None

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    @property
    def connected(self) -> bool:
        """True while the port is open (False during an outage)."""
        return self._ser is not None

    @property
    def current_outage(self) -> Outage | None:
        """The outage in progress, or None."""
        o = self._outage
        return o if o is not None and o.end_host_s is None else None

    @property
    def connection(self) -> int:
        """Openings of the port so far (1 after `open()`, +1 per reconnect)."""
        return self._connection

    def snapshot(self, now_s: float | None = None) -> dict:
        """A consistent copy of the link's state, for views and summaries (any thread).

        Returns
        -------
        dict
            ``port``, ``connected``, ``connection``, ``reconnects``, ``disconnects``,
            ``open_failures``, ``time_without_data_s``, ``samples_lost_in_outages``,
            ``bytes_read``, ``queue_overflows``, ``unmatched_replies``, ``frames_from_device``
            (accepted frames other than COMMAND echoes), ``clock`` (DeviceClock
            snapshot), ``decoder`` (counters), ``identify`` (the last IDENTIFY frame or None),
            ``identified`` (an IDENTIFY came in the current connection), ``outage`` (None, or
            the one in progress: ``duration_s``, ``reason``, ``reopen_attempts``),
            ``since_last_byte_s``, ``since_last_sample_s`` (host seconds, None before any).
        """
        with self._lock:
            now = now_s if now_s is not None else self._time()
            ls = self.stats
            cur = self.current_outage
            return {
                "port": self.port, "connected": self.connected, "connection": self._connection,
                "reconnects": ls.reconnects, "disconnects": ls.disconnects, "open_failures": ls.open_failures,
                "time_without_data_s": ls.time_without_data_s(now),
                "samples_lost_in_outages": ls.samples_lost_in_outages(),
                "bytes_read": ls.bytes_read, "queue_overflows": ls.queue_overflows,
                "unmatched_replies": ls.unmatched_replies, "frames_from_device": ls.frames_from_device,
                "clock": self.clock.snapshot(),
                "decoder": self.decoder.stats.as_dict(), "identify": self.identify,
                "identified": self._identified.is_set(),
                "outage": None if cur is None else {"duration_s": cur.duration_s(now), "reason": cur.reason,
                                                    "reopen_attempts": cur.reopen_attempts},
                "since_last_byte_s": None if self._last_rx_s is None else max(0.0, now - self._last_rx_s),
                "since_last_sample_s": (None if self._last_sample_rx_s is None
                                        else max(0.0, now - self._last_sample_rx_s)),
            }

    def wait_identify(self, timeout_s: float = 3.5) -> IdentifyFrame | None:
        """The IDENTIFY frame of the current connection, waiting up to `timeout_s` for it.

        The link asks on every connection (`identify_on_connect`); this only waits. Returns
        None if none came (the device does not answer, or the link asks nothing).
        """
        if self._identified.wait(timeout_s):
            return self.identify
        return None

    def host_time_s(self, t_us: int, near_host_s: float | None = None) -> float:
        """``clock.to_host_s`` under the reader's lock (safe from any thread)."""
        with self._lock:
            return self.clock.to_host_s(t_us, near_host_s)

    #: At a frame boundary the reader waits for a whole SAMPLE frame if a sample came within this time.
    STREAMING_WITHIN_S = 0.1

    # -- reading ----------------------------------------------------------------------------
    def read(self, timeout_s: float | None = None) -> Received | None:
        """Next received frame, or None after `timeout_s` without one.

        Raises
        ------
        ProtocolVersionError
            The device speaks another protocol version (after the frames before it).
        LinkError
            The port vanished and did not come back within `give_up_after_s`.
        """
        try:
            return self._q.get_nowait()
        except queue.Empty:
            pass
        if self._fatal is not None:
            raise self._fatal
        if timeout_s is not None and timeout_s <= 0:
            return None              # nothing queued: no second, waiting get (the session loop's drain)
        try:
            return self._q.get(timeout=timeout_s)
        except queue.Empty:
            if self._fatal is not None:
                raise self._fatal
            return None

    def __iter__(self):
        """Received frames until `close()` (raises as `read` does)."""
        while True:
            item = self.read(0.1)
            if item is not None:
                yield item
            elif self._thread is None and self._q.empty():
                return

    # -- commands ---------------------------------------------------------------------------
    def send_raw(self, data: bytes) -> None:
        """Write bytes as they are (tools and tests; `send_command` for commands)."""
        with self._ser_lock:
            ser = self._ser
            if ser is None:
                raise LinkError(f"cannot write to {self.port}: the port is not open (link down, reconnecting)")
            try:
                ser.write(data)
                ser.flush()
            except (serial.SerialException, OSError) as exc:
                raise LinkError(f"write to {self.port} failed: {exc}") from exc

    def send_command(self, code, timeout_s: float = 1.0) -> ReplyFrame:
        """Send a COMMAND and wait for the REPLY with its token.

        Parameters
        ----------
        code : CommandCode or int
            START, STOP, IDENTIFY or PING.
        timeout_s : float
            How long to wait for the reply.

        Returns
        -------
        ReplyFrame
            The device's reply (``reply.ok`` says whether it was done).

        Raises
        ------
        LinkError
            No reply within `timeout_s`, or the port is down.
        ProtocolError
            `code` is not a command code.
        """
        try:
            code = C.CommandCode(code)
        except ValueError as exc:
            raise ProtocolError(f"unknown command code {code!r}; expected one of "
                                f"{', '.join(f'{c.name}={int(c)}' for c in C.CommandCode)}") from exc
        with self._waiters_lock:
            token = self._next_token
            self._next_token = (token + 1) & 0xFF
            waiter = _Waiter(int(code))
            self._waiters[token] = waiter
        try:
            self.send_raw(encode_command(code, token))
            with self._lock:
                self.stats.commands_sent += 1
            if not waiter.event.wait(timeout_s):
                if self._fatal is not None:
                    raise self._fatal
                raise LinkError(f"no REPLY to {code.name} (token {token}) from {self.port} "
                                f"within {timeout_s:g} s")
            return waiter.reply
        finally:
            with self._waiters_lock:
                self._waiters.pop(token, None)

    # -- identity on connect ----------------------------------------------------------------
    def _connected_anew(self):
        """A new opening of the port (under the lock): count it, plan the IDENTIFY request."""
        self._connection += 1
        self._identified.clear()
        self._identify_asked = 0
        self._after_identify_reply = False
        self._identify_next_s = self._time() if self.identify_on_connect else None

    def _maybe_identify(self):
        """Send IDENTIFY if it is due in this connection (reader thread, and `open()`)."""
        with self._lock:
            due = self._identify_next_s
            if due is None or self._time() < due or self._ser is None:
                return
            if self._identified_connection == self._connection or self._identify_asked >= self.identify_attempts:
                self._identify_next_s = None
                return
            self._identify_asked += 1
            self._identify_next_s = self._time() + self.identify_retry_s
            attempt = self._identify_asked
        with self._waiters_lock:
            token = self._next_token
            self._next_token = (token + 1) & 0xFF
            self._waiters[token] = _Waiter(int(C.CommandCode.IDENTIFY), auto=True)
        try:
            self.send_raw(encode_command(C.CommandCode.IDENTIFY, token))
            with self._lock:
                self.stats.commands_sent += 1
            log.debug("asked %s to identify (attempt %d, token %d)", self.port, attempt, token)
        except LinkError as exc:
            with self._waiters_lock:
                self._waiters.pop(token, None)
            log.debug("IDENTIFY request to %s not sent: %s", self.port, exc)

    # -- reader thread ----------------------------------------------------------------------
    def _run(self):
        backoff = self.backoff_initial_s
        while not self._stop.is_set():
            if self._ser is None:
                if not self._try_reopen():
                    self._stop.wait(backoff)
                    backoff = min(backoff * 2.0, self.backoff_max_s)
                    with self._lock:
                        if self._gave_up():
                            return
                else:
                    backoff = self.backoff_initial_s
                continue
            self._maybe_identify()
            try:
                data = self._read_some(self._ser)
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                # TypeError/AttributeError: pyserial on a port closed under it
                self._drop(f"read failed: {exc}")
                continue
            now = self._time()
            if data:
                try:
                    with self._lock:
                        self._on_data(data, now)
                except Exception as exc:  # a bug: end the link with a message, not a silent stall
                    log.exception("reader of %s failed", self.port)
                    self._fatal = LinkError(
                        f"internal error while reading {self.port}: {type(exc).__name__}: {exc} (a bug in alfs: "
                        f"please report it with the output of -vv)")
                    return
                if self._fatal is not None:
                    return
            elif now - self._last_rx_s > self.stale_timeout_s:
                self._drop(f"no data for {now - self._last_rx_s:.1f} s")

    def _read_some(self, ser) -> bytes:
        """The next bytes from the port (the reader thread), waking when the frame in progress can be complete.

        A frame trickles in over ~3 ms (16 bytes at 57600 baud) and a plain ``read`` wakes for every few bytes
        (about 3.4 wake-ups per frame, ~4 % of a core in the session). On a POSIX tty the kernel can wait
        instead: with VTIME = 0 its poll reports the port readable only once VMIN bytes are there (n_tty), so
        VMIN is set to what the frame in progress still needs (`Decoder.wire_bytes_missing`) and, at a frame
        boundary, to a SAMPLE frame's length while samples flow (the shortest device frame otherwise). A frame
        is therefore read the moment its last byte arrives, never later; a shorter frame with nothing after it
        (a reply at a boundary while streaming) is read at the read timeout (`read_timeout_s`) by a second,
        VMIN = 1 read. Ports without a tty file descriptor (pyserial URLs) read as before.
        """
        need = self.decoder.wire_bytes_missing()
        if need == 0:
            streaming = (self._last_sample_rx_s is not None
                         and self._time() - self._last_sample_rx_s < self.STREAMING_WITHIN_S)
            need = DEVICE_WIRE_LENGTH[C.TYPE_SAMPLE] if streaming else MIN_DEVICE_WIRE_LENGTH
        if not self._set_vmin(ser, need):
            need = 1
        self.stats.reads += 1
        data = ser.read(max(need, ser.in_waiting))
        if not data and need > 1 and ser.in_waiting:
            self._set_vmin(ser, 1)      # fewer bytes than that came within the read timeout: take them
            self.stats.reads += 1
            data = ser.read(ser.in_waiting)
        return data

    def _set_vmin(self, ser, n: int) -> bool:
        """termios VMIN of the port's tty (VTIME stays 0); False when the port has none."""
        if ser is not self._vmin_port:
            self._vmin_port, self._vmin, self._vmin_attrs = ser, None, None
            fd = getattr(ser, "fd", None)
            if termios is not None and isinstance(fd, int):
                try:
                    attrs = termios.tcgetattr(fd)
                    if attrs[6][termios.VTIME] in (0, b"\x00"):
                        self._vmin_attrs = attrs
                except (termios.error, OSError, ValueError):
                    pass
        attrs = self._vmin_attrs
        if attrs is None:
            return False
        n = max(1, min(255, int(n)))
        if n != self._vmin:
            attrs[6][termios.VMIN] = n
            try:
                termios.tcsetattr(ser.fd, termios.TCSANOW, attrs)
            except (termios.error, OSError, ValueError, TypeError):
                self._vmin_attrs = None
                return False
            self._vmin = n
        return True

    def _drop(self, reason):
        with self._lock:
            self._drop_locked(reason)

    def _drop_locked(self, reason):
        with self._ser_lock:
            if self._ser is not None:
                try:
                    self._ser.close()
                except Exception:
                    pass
                self._ser = None
        start = self._last_rx_s if self._last_rx_s is not None else self._time()
        self._outage = Outage(start_host_s=start, reason=reason)
        self._identified.clear()
        self.stats.outages.append(self._outage)
        self._awaiting = {0, 1}
        self.decoder.discard_partial()
        log.warning("link to %s lost (%s); reconnecting", self.port, reason)

    def _try_reopen(self):
        try:
            ser = open_serial(self.port, self.baudrate, self.read_timeout_s, exclusive=self.exclusive)
        except PortInUseError as exc:
            with self._lock:
                self.stats.open_failures += 1
                if self._outage is not None:
                    self._outage.reopen_attempts += 1
                    first = self._outage.reopen_attempts == 1 or "in use" not in self._outage.reason
                    if first:
                        self._outage.reason += "; port taken by another program"
                        log.warning("%s", exc)
            return False
        except LinkError as exc:
            with self._lock:
                self.stats.open_failures += 1
                if self._outage is not None:
                    self._outage.reopen_attempts += 1
            log.debug("reopen of %s failed: %s", self.port, exc)
            return False
        with self._lock:
            with self._ser_lock:
                self._ser = ser
            self.stats.opens += 1
            self.stats.reconnects += 1
            self._last_rx_s = self._time()
            self._connected_anew()
        log.info("reopened %s", self.port)
        return True

    def _gave_up(self):
        o = self._outage
        if self.give_up_after_s is not None and o is not None and o.end_host_s is None:
            if o.duration_s(self._time()) > self.give_up_after_s:
                self._fatal = LinkError(
                    f"{self.port} vanished ({o.reason}) and did not come back within "
                    f"{self.give_up_after_s:g} s ({o.reopen_attempts} attempts)")
                log.error("%s", self._fatal)
                return True
        return False

    def _on_data(self, data, now):
        self._last_rx_s = now
        self.stats.bytes_read += len(data)
        o = self._outage
        if o is not None and o.end_host_s is None:
            o.end_host_s = now
            log.info("data from %s again after %.2f s", self.port, o.duration_s(now))
        frames = self.decoder.feed(data)
        for f in frames:
            self._on_frame(f, now)
        if self.decoder.foreign_version is not None:
            self._fatal = _version_error(self.port, self.decoder.foreign_version)
            log.error("%s", self._fatal)

    def _on_frame(self, f, now):
        t_host = t_dev = None
        answer = self._after_identify_reply
        if not isinstance(f, CommandFrame):
            self.stats.frames_from_device += 1
        self._after_identify_reply = isinstance(f, ReplyFrame) and f.code == C.CommandCode.IDENTIFY
        if isinstance(f, IdentifyFrame):
            self.identify = f
            self._identified_connection = self._connection
            self._identified.set()
            if not answer:  # unsolicited: sent at boot, the device clock and seq restarted
                log.info("%s sent IDENTIFY unasked: the device (re)booted", self.port)
                self.clock.reset()
                self._next_seq = [None, None]
                self._last_dev_us = [None, None]
        elif isinstance(f, StatusFrame):
            self.status = f
        t_us = getattr(f, "t_us", None)
        if t_us is not None:
            t_dev = self.clock.observe(t_us, now)
            t_host = self.clock.to_host_s_unwrapped(t_dev)
        if isinstance(f, SampleFrame):
            self._account_sample(f, t_dev)
            if not f.timeout:
                self._last_sample_rx_s = now
        elif isinstance(f, ReplyFrame):
            with self._waiters_lock:
                w = self._waiters.get(f.token)
                if w is not None and w.auto and w.code == f.code:
                    del self._waiters[f.token]
            if w is not None and w.code == f.code and w.reply is None:
                w.reply = f
                w.event.set()
            else:
                self.stats.unmatched_replies += 1
        item = Received(f, now, t_host, t_dev, self._connection)
        try:
            self._q.put_nowait(item)
        except queue.Full:
            try:
                self._q.get_nowait()
            except queue.Empty:
                pass
            self.stats.queue_overflows += 1
            self._q.put_nowait(item)

    def _account_sample(self, f, t_dev):
        c = f.chip
        if c in self._awaiting:
            self._awaiting.discard(c)
            if self._next_seq[c] is not None:
                self._outage.samples_lost[c] = (f.seq - self._next_seq[c]) & 0xFFFF
                self._outage.device_gap_s[c] = (t_dev - self._last_dev_us[c]) * 1e-6
        self._next_seq[c] = f.seq if f.timeout else (f.seq + 1) & 0xFFFF
        self._last_dev_us[c] = t_dev


def _version_error(port, version):
    host = C.PROTOCOL_VERSION
    if version is not None and version > host:
        advice = "update the host software (the alfs package)"
    else:
        advice = f"flash firmware that speaks protocol v{host}"
    return ProtocolVersionError(
        f"device on {port} speaks protocol v{version}, this host speaks v{host}; {advice} "
        f"(see docs/protocol.md)")
