"""The Bluetooth link between the simulated board and the host: a pty at a stable path, with byte errors.

The host opens `host_path` (a symlink to a pty slave, as it opens ``/dev/rfcomm0``); `ByteLink` moves bytes
between that pty and the simulated board's own pty (`board_path`, the harness's ``--pty-link`` symlink).
It follows the board's link: when the board's pty closes (the harness's ``link 0``: a Bluetooth drop) it closes
the host's pty and removes `host_path` (the host's reads fail, as on an rfcomm node after a drop); when the
board's pty is back it makes a new pty and the symlink again, so that the host's reconnect finds it.

Byte errors (`set_errors`): from the board towards the host, each byte is with probability ``p`` replaced by
a random other value (corrupted), left out (dropped), or followed by a random extra byte (inserted), each
kind a third of the errors; seeded. Counters in `stats`; every error is logged with its time and the byte
offset in the stream, so that a test can tell what the host was given.

The forwarding runs in a process of its own (`ByteLink` starts it): in the test process it would share the
interpreter with the EMG amplifier and the push player, and their pauses would delay bytes (a host-side stall
the product would rightly call a fault). Why here and not in the harness: the harness's pty is the UART; errors on the radio link belong between the
two, and the harness (owned by the firmware's engineer) has no such knob.
"""
from __future__ import annotations

import errno
import os
import random
import select
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class LinkStats:
    bytes_in: int = 0
    bytes_out: int = 0
    corrupted: int = 0
    dropped: int = 0
    inserted: int = 0
    drops: int = 0
    events: list = field(default_factory=list)     # (t_s, kind, offset)


class _Forwarder:
    def __init__(self, board_path, host_path, seed: int = 1):
        self.board_path = Path(board_path)
        self.host_path = Path(host_path)
        self.rng = random.Random(seed)
        self.p = 0.0
        self.stats = LinkStats()
        self._stop = threading.Event()
        self._thread = None
        self._board = None
        self._master = self._slave = None
        self._lock = threading.Lock()
        self.up = threading.Event()
        self.shared_p = None

    # -- control --------------------------------------------------------------------------------------------
    def start(self, timeout_s: float = 10.0) -> "ByteLink":
        deadline = time.monotonic() + timeout_s
        while not self._open_board():
            if time.monotonic() > deadline:
                raise RuntimeError(f"the board's pty {self.board_path} did not appear")
            time.sleep(0.01)
        self._open_host()
        self._thread = threading.Thread(target=self._run, name="byte-link", daemon=True)
        self._thread.start()
        return self


    def close(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self._close_host()
        if self._board is not None:
            try:
                os.close(self._board)
            except OSError:
                pass
            self._board = None

    # -- internals ------------------------------------------------------------------------------------------
    def _open_board(self) -> bool:
        try:
            fd = os.open(str(self.board_path), os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return False
        tty.setraw(fd)
        self._board = fd
        return True

    def _open_host(self):
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        name = os.ttyname(self._slave)
        tmp = self.host_path.with_suffix(".tmp")
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
        tmp.symlink_to(name)
        os.replace(tmp, self.host_path)
        self.up.set()

    def _close_host(self):
        self.up.clear()
        try:
            if self.host_path.is_symlink():
                self.host_path.unlink()
        except OSError:
            pass
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None

    def _spoil(self, data: bytes) -> bytes:
        p = self.p
        if p <= 0.0:
            return data
        out = bytearray()
        now = time.monotonic()
        for b in data:
            off = self.stats.bytes_in
            self.stats.bytes_in += 1
            if self.rng.random() < p:
                kind = self.rng.randrange(3)
                if kind == 0:
                    out.append(b ^ self.rng.randrange(1, 256))
                    self.stats.corrupted += 1
                    self.stats.events.append((now, "corrupt", off))
                elif kind == 1:
                    self.stats.dropped += 1
                    self.stats.events.append((now, "drop", off))
                else:
                    out.append(b)
                    out.append(self.rng.randrange(256))
                    self.stats.inserted += 1
                    self.stats.events.append((now, "insert", off))
            else:
                out.append(b)
        return bytes(out)

    def _board_gone(self):
        """The board's pty closed (Bluetooth drop): take the host's side down, wait for the board's."""
        self.stats.drops += 1
        try:
            os.close(self._board)
        except OSError:
            pass
        self._board = None
        self._close_host()
        while not self._stop.is_set():
            if self._open_board():
                self._open_host()
                return
            time.sleep(0.005)

    def _run(self):
        while not self._stop.is_set():
            fds = [self._board, self._master]
            try:
                ready, _, _ = select.select(fds, [], [], 0.05)
            except (OSError, ValueError):
                ready = []
            if self._board in ready:
                try:
                    data = os.read(self._board, 4096)
                except BlockingIOError:
                    data = None
                except OSError as exc:
                    if exc.errno in (errno.EIO, errno.EBADF):
                        self._board_gone()
                        continue
                    raise
                if data == b"":
                    self._board_gone()
                    continue
                if data:
                    self.p = float(self.shared_p.value) if self.shared_p is not None else self.p
                    if self.p <= 0.0:
                        self.stats.bytes_in += len(data)
                    data = self._spoil(data)
                    self.stats.bytes_out += len(data)
                    try:
                        os.write(self._master, data)
                    except (BlockingIOError, OSError):
                        pass        # nobody reads the host's side (between sessions): bytes are lost
            if self._master is not None and self._master in ready:
                try:
                    data = os.read(self._master, 4096)
                except (BlockingIOError, OSError):
                    data = b""
                if data and self._board is not None:
                    try:
                        os.write(self._board, data)
                    except OSError:
                        pass


def _serve(board_path, host_path, seed, shared_p, ready, stop, counters):
    """The link's own process (module docstring): forwards until `stop` is set."""
    fw = _Forwarder(board_path, host_path, seed)
    fw.shared_p = shared_p
    fw.start()
    ready.set()
    while not stop.wait(0.1):
        s = fw.stats
        counters[:] = [s.bytes_in, s.bytes_out, s.corrupted, s.dropped, s.inserted, s.drops]
    fw.close()


class ByteLink:
    """The link in a process of its own (a Bluetooth link is not part of the test program: its forwarding must
    not wait for the test process's threads). `set_errors(p)` changes the byte error probability at once."""

    def __init__(self, board_path, host_path, seed: int = 1):
        import multiprocessing as mp

        self._ctx = mp.get_context("spawn")
        self.board_path, self.host_path, self.seed = Path(board_path), Path(host_path), seed
        self._p = self._ctx.Value("d", 0.0)
        self._ready = self._ctx.Event()
        self._stop = self._ctx.Event()
        self._counters = self._ctx.Array("q", 6)
        self._proc = None

    def start(self, timeout_s: float = 20.0) -> "ByteLink":
        self._proc = self._ctx.Process(target=_serve, args=(str(self.board_path), str(self.host_path), self.seed,
                                                            self._p, self._ready, self._stop, self._counters),
                                       name="byte-link", daemon=True)
        self._proc.start()
        if not self._ready.wait(timeout_s):
            self.close()
            raise RuntimeError(f"the Bluetooth link process did not start ({self.board_path} -> {self.host_path})")
        return self

    def set_errors(self, p: float) -> float:
        """Byte error probability from now on (0 = clean); returns the host time it was set."""
        t = time.monotonic()
        self._p.value = float(p)
        return t

    @property
    def stats(self) -> LinkStats:
        c = list(self._counters)
        return LinkStats(bytes_in=c[0], bytes_out=c[1], corrupted=c[2], dropped=c[3], inserted=c[4], drops=c[5])

    def close(self):
        if self._proc is not None:
            self._stop.set()
            self._proc.join(3.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(2.0)
            self._proc = None
