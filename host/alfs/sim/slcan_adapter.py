"""A simulated slcan USB-CAN adapter on a pty, bridging the host's serial port to a python-can bus.

The host opens the pty's slave path with python-can's ``slcan`` interface exactly as it would open a
CANable's ``/dev/ttyACM0``; on the other side the adapter puts the frames on a python-can bus (a
``virtual`` bus in the simulated node's process) and reports the frames it receives from there.
The protocol itself is `alfs.sim.slcan_protocol` (no I/O); this module only moves bytes.

`vanish()` closes the pty as an unplugged adapter would (the host's reads then fail).
`set_corruption()` flips bits in the bytes sent to the host, as a flaky USB-serial line would: a
fraction of all bytes (noise) and/or the next N bytes (a burst). The slcan lines carry no checksum,
so a flipped bit gives either a line that is not slcan or a well-formed frame with a wrong id, length
or data; the host must not act on either as on a good frame.
"""
from __future__ import annotations

import errno
import logging
import os
import random
import select
import threading
import time
import tty
from pathlib import Path

import can

from alfs.sim.slcan_protocol import SlcanAdapterProtocol, StatusFlag

log = logging.getLogger(__name__)


MAX_BACKLOG = 16384     # bytes queued for a host that does not read; beyond, whole frames are dropped


class SlcanPtyAdapter:
    """Bridge a pty (host side: `port`) and `bus` (bus side) through a `SlcanAdapterProtocol`.

    Parameters
    ----------
    bus : can.BusABC
        The adapter's side of the simulated CAN bus; the adapter owns it and shuts it down.
    link : str or Path, optional
        Also make this path a symlink to the pty (removed by `close` and `vanish`).
    clock : callable
        Seconds (monotonic) for the ``Z1`` time stamps.
    """

    def __init__(self, bus: can.BusABC, *, link: str | Path | None = None, clock=time.monotonic) -> None:
        self.bus = bus
        self.protocol = SlcanAdapterProtocol()
        self._clock = clock
        self._t0 = clock()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port = os.ttyname(self._slave)
        self.link = Path(link) if link else None
        if self.link is not None:
            if self.link.is_symlink() or self.link.exists():
                self.link.unlink()
            self.link.symlink_to(self.port)
        self._lock = threading.Lock()            # protocol state and pty writes
        self._out = bytearray()                  # lines not yet taken by the pty (never a partial line lost)
        self._stop = threading.Event()
        self.corrupt_byte_fraction = 0.0         # corruption knob: probability per byte sent to the host
        self.corrupt_burst_bytes = 0             # ... and the next N bytes sent to the host, each
        self.corrupted_bytes = 0                 # bytes spoiled so far (status, tests)
        self._rng = random.Random()
        self._threads = [threading.Thread(target=self._host_to_bus, name="slcan-host-rx", daemon=True),
                         threading.Thread(target=self._bus_to_host, name="slcan-bus-rx", daemon=True)]
        self.closed = False

    def start(self) -> "SlcanPtyAdapter":
        for th in self._threads:
            th.start()
        return self

    # -- fault knobs --------------------------------------------------------------------------------
    def set_bus_off(self, on: bool) -> None:
        with self._lock:
            self.protocol.bus_off = bool(on)
            if on:
                self.protocol.flags |= StatusFlag.BUS_ERROR | StatusFlag.ERROR_PASSIVE

    def set_error_replies(self, on: bool) -> None:
        with self._lock:
            self.protocol.error_replies = bool(on)

    def set_corruption(self, byte_fraction: float = 0.0, burst_bytes: int = 0, seed: int | None = None) -> None:
        """Spoil bytes sent to the host: each with probability `byte_fraction` (0-1), and the next
        `burst_bytes` bytes all; (0, 0) turns it off. `seed` makes the pattern repeatable."""
        if not 0.0 <= byte_fraction <= 1.0:
            raise ValueError(f"byte_fraction {byte_fraction}: expected 0-1")
        if burst_bytes < 0:
            raise ValueError(f"burst_bytes {burst_bytes}: expected >= 0")
        with self._lock:
            self.corrupt_byte_fraction = float(byte_fraction)
            self.corrupt_burst_bytes = int(burst_bytes)
            if seed is not None:
                self._rng.seed(seed)

    def vanish(self) -> None:
        """Close the pty as an unplugged USB adapter: the host's next read or write fails."""
        self._stop.set()
        self._close_fds()
        self._unlink()

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            if th.is_alive() and th is not threading.current_thread():
                th.join(timeout=2.0)
        self._close_fds()
        self._unlink()
        try:
            self.bus.shutdown()
        except Exception:                       # shutting down twice is harmless
            log.debug("bus shutdown", exc_info=True)

    # -- internals ----------------------------------------------------------------------------------
    def _close_fds(self) -> None:
        with self._lock:
            if self.closed:
                return
            self.closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass

    def _unlink(self) -> None:
        if self.link is not None and self.link.is_symlink():
            try:
                self.link.unlink()
            except OSError:
                pass

    def _write_host(self, data: bytes) -> bool:
        """Queue whole lines for the host and write what the pty takes, without blocking.

        A USB adapter whose host does not read drops whole frames (its FIFO is full), it never sends
        half a line: so a line is queued whole or not at all (then flagged as an overrun).
        """
        if len(self._out) + len(data) > MAX_BACKLOG:
            return False
        self._out += self._corrupt(data)
        self._flush_host()
        return True

    def _corrupt(self, data: bytes) -> bytes:
        """The corruption knob on the wire to the host: one random bit flipped per spoiled byte (a
        noisy UART line; CR and BELL may be hit too, which splits or merges lines)."""
        if not (self.corrupt_burst_bytes or self.corrupt_byte_fraction):
            return data
        out = bytearray(data)
        for i in range(len(out)):
            if self.corrupt_burst_bytes:
                self.corrupt_burst_bytes -= 1
            elif not self._rng.random() < self.corrupt_byte_fraction:
                continue
            out[i] ^= 1 << self._rng.randrange(8)
            self.corrupted_bytes += 1
        return bytes(out)

    def _flush_host(self) -> None:
        while self._out:
            try:
                n = os.write(self._master, self._out)
            except BlockingIOError:
                return
            except OSError as exc:
                if exc.errno in (errno.EIO, errno.EBADF):
                    return
                raise
            del self._out[:n]

    def _host_to_bus(self) -> None:
        while not self._stop.is_set():
            try:
                with self._lock:
                    pending = bool(self._out)
                ready, writable, _ = select.select([self._master], [self._master] if pending else [], [], 0.05)
                if writable:
                    with self._lock:
                        if not self.closed:
                            self._flush_host()
                if not ready:
                    continue
                data = os.read(self._master, 4096)
            except (OSError, ValueError) as exc:
                if self._stop.is_set() or self.closed:
                    return
                if getattr(exc, "errno", None) == errno.EIO:
                    time.sleep(0.01)               # no host has the pty open: wait for one
                    continue
                log.error("slcan adapter: pty read failed: %s", exc)
                return
            if not data:
                continue
            with self._lock:
                result = self.protocol.feed(data)
                if result.reply and not self.closed:
                    self._write_host(bytes(result.reply))
            for msg in result.to_bus:
                try:
                    self.bus.send(msg)
                except can.CanError as exc:
                    log.error("slcan adapter: bus send failed: %s", exc)

    def _bus_to_host(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except can.CanError as exc:
                if self._stop.is_set():
                    return
                log.error("slcan adapter: bus receive failed: %s", exc)
                return
            if msg is None:
                continue
            t_ms = int((self._clock() - self._t0) * 1000)
            with self._lock:
                if self.closed:
                    return
                line = self.protocol.format_rx(msg, t_ms)
                if line is not None and not self._write_host(line):
                    self.protocol.overrun()
