"""The simulated RehaStim2: its own process on a pty, speaking the device side of ScienceMode2.

``python -m alfs.sim.rehastim2`` (or ``alfs sim-stimulator rehastim2``) opens a pty, prints the port
to open (as ``/dev/ttyUSB0`` with a real device; pysciencemode opens it at 460800 baud 8E1, which a pty
ignores) and runs `alfs.sim.rehastim2_device.RehaStim2Device` on it until SIGTERM/SIGINT or ``quit``.
Every event (received command with its time, reply, output change, watchdog lapse, knob) is appended
as one JSON object per line to the log file, flushed at once: tests read it while the device runs.
Times are ``time.monotonic()`` (CLOCK_MONOTONIC, shared by every process of the machine, so host and
device times compare directly).

Fault knobs, through the control socket (mode 0600, `alfs.sim.control_socket`):

=====================  ===================================================================================
``error CODE [N]``     answer the next N (default 1) acknowledged commands with result CODE (-1 transfer,
                       -2 parameter, -3 wrong mode, -8 busy) without executing them
``stim-error CODE``    a stimulation error now (-1 emergency switch, -2 electrode, -3 module): output
                       stops, start mode, StimulationError sent
``silent on|off``      send nothing (as a broken TX line: commands are still received and executed)
``delay MS``           send every reply MS ms late
``corrupt tx|rx N``    spoil the checksum of the next N packets sent (tx) or received (rx); N = -1: all
``vanish``             the USB device disappears: the pty closes, the device keeps running on its own
                       watchdog (output stops 1.2 s after the last valid packet)
``clear``              every knob off
``state``              one line: connected, mode, stimulating, output, knobs
``quit``               end the process
=====================  ===================================================================================

`SimulatedRehaStim2` starts the process and drives the knobs; it always ends the process (stop, with
block, interpreter exit).
"""
from __future__ import annotations

import argparse
import atexit
import json
import logging
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import termios
import threading
import time
import tty
from collections import deque
from pathlib import Path

from alfs.errors import ConfigError, LinkError
from alfs.sim.control_socket import ControlClient, ControlServer
from alfs.sim.rehastim2_device import WATCHDOG_TIMEOUT_S, RehaStim2Device

log = logging.getLogger(__name__)

READY_PREFIX = "SIMSTIM READY "
SIM_STIMULATOR_KIND = "rehastim2"
"""`alfs sim-stimulator rehastim2` (alfs.cli.cmd_sim_stimulator) runs `run` with `build_parser`'s options."""


class _DeviceProcess:
    """The select loop of the simulated device (runs in the device's own process)."""

    def __init__(self, log_path: Path, control_path: Path, link: Path | None, latency_s: float = 0.0):
        self.log_file = open(log_path, "a", buffering=1, encoding="utf-8")
        self.device = RehaStim2Device(log=self._log)
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)              # no echo, no line discipline: bytes pass as they are
        self._line = termios.tcgetattr(self.slave)
        self.line_resets = 0
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self.slave)
        self.link = link
        if link is not None:
            if link.is_symlink() or link.exists():
                if not link.is_symlink():
                    raise ConfigError(f"--link {link}: a file that is not a symlink is in the way")
                link.unlink()
            link.symlink_to(self.port)
        self.control = ControlServer(control_path, self._command)
        self.latency_s = float(latency_s)
        self.silent = False
        self.delay_s = 0.0
        self.corrupt = {"tx": 0, "rx": 0}
        self.vanished = False
        self.running = True
        self._out: deque[tuple[float, bytes]] = deque()

    # -- logging ----------------------------------------------------------------------------------------------
    def _log(self, record: dict) -> None:
        self.log_file.write(json.dumps(record, separators=(",", ":")) + "\n")

    # -- knobs ---------------------------------------------------------------------------------------------------
    def _command(self, line: str) -> str:
        parts = line.split()
        if not parts:
            return "error empty command"
        name, args = parts[0], parts[1:]
        now = time.monotonic()
        self._log({"t_s": now, "ev": "knob", "command": line})
        if name == "state":
            d = self.device
            return "ok " + json.dumps({
                "connected": d.connected, "mode": d.mode, "stimulating": d.stimulating, "vanished": self.vanished,
                "output": {str(ch): [o.current_ma, o.pulse_width_us, o.mode] for ch, o in sorted(d.output.items())},
                "silent": self.silent, "delay_ms": self.delay_s * 1000, "corrupt": self.corrupt,
                "port": self.port, "line_resets": self.line_resets}, separators=(",", ":"))
        if name == "error":
            code = int(args[0])
            count = int(args[1]) if len(args) > 1 else 1
            if code not in (-1, -2, -3, -8):
                return "error code must be -1, -2, -3 or -8"
            self.device.force_error(code, count)
            return "ok"
        if name == "stim-error":
            for wire in self.device.stimulation_error(int(args[0]), now):
                self._queue(wire, now)
            return "ok"
        if name == "silent":
            self.silent = args[:1] == ["on"]
            return "ok"
        if name == "delay":
            self.delay_s = max(0.0, float(args[0]) / 1000.0)
            return "ok"
        if name == "corrupt":
            if len(args) != 2 or args[0] not in ("tx", "rx"):
                return "error usage: corrupt tx|rx N"
            self.corrupt[args[0]] = int(args[1])
            return "ok"
        if name == "vanish":
            self._vanish(now)
            return "ok"
        if name == "clear":
            self.silent, self.delay_s, self.corrupt = False, 0.0, {"tx": 0, "rx": 0}
            self.device.force_error(0, 0)
            return "ok"
        if name == "quit":
            self.running = False
            return "ok"
        return f"error unknown command {name!r} (state, error, stim-error, silent, delay, corrupt, vanish, clear, quit)"

    def _vanish(self, now: float) -> None:
        if self.vanished:
            return
        self.vanished = True
        self._log({"t_s": now, "ev": "vanish", "note": "pty closed; the device runs on until its watchdog lapses"})
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link is not None:
            try:
                self.link.unlink()
            except FileNotFoundError:
                pass
        self._out.clear()

    # -- transport -----------------------------------------------------------------------------------------------
    def _restore_line_speed(self, now: float) -> None:
        """Put the pty's line speed back to its own after a client set it, so that the next client can
        open the port again, as a real RehaStim2's USB-serial adapter can be reopened.

        A pty keeps no parity bit: Linux clears PARENB on every setting. pyserial opens at 460800 8E1;
        glibc's tcsetattr reads the setting back and reports EINVAL when PARENB did not stick, unless the
        speed changed (seen with glibc 2.36 on Linux 6.x): so once one client has set 460800, every later
        open at 460800 8E1 fails with ``(22, 'Invalid argument')``. The other flags (raw mode) are left
        as the client set them; a pty moves bytes at any speed.
        """
        try:
            attrs = termios.tcgetattr(self.slave)
        except termios.error:
            return
        base = self._line
        cbaud = termios.CBAUD
        if attrs[4] == base[4] and attrs[5] == base[5] and attrs[2] & cbaud == base[2] & cbaud:
            return
        speed = attrs[4]
        attrs[4], attrs[5] = base[4], base[5]
        attrs[2] = (attrs[2] & ~cbaud) | (base[2] & cbaud)
        try:
            termios.tcsetattr(self.slave, termios.TCSANOW, attrs)
        except termios.error as exc:
            self._log({"t_s": now, "ev": "line_reset_failed", "why": str(exc)})
            return
        self.line_resets += 1
        self._log({"t_s": now, "ev": "line_reset", "client_speed_code": speed})

    def _queue(self, wire: bytes, now: float) -> None:
        if self.corrupt["tx"]:
            wire = bytearray(wire)
            wire[2] ^= 0x01           # the (stuffed) checksum: framing intact, CRC wrong
            wire = bytes(wire)
            if self.corrupt["tx"] > 0:
                self.corrupt["tx"] -= 1
            self._log({"t_s": now, "ev": "knob_corrupted_tx", "raw": wire.hex()})
        self._out.append((now + self.latency_s + self.delay_s, wire))

    def _flush_due(self, now: float) -> None:
        while self._out and self._out[0][0] <= now:
            _, wire = self._out.popleft()
            if self.vanished:
                continue
            if self.silent:
                self._log({"t_s": now, "ev": "tx_dropped", "why": "silent", "raw": wire.hex()})
                continue
            if not self.device.connected:
                # nobody may be listening: a USB-serial device's unread bytes are lost, not queued for hours
                try:
                    termios.tcflush(self.slave, termios.TCIFLUSH)
                except termios.error:
                    pass
            try:
                os.write(self.master, wire)
            except BlockingIOError:
                self._log({"t_s": now, "ev": "tx_dropped", "why": "pty buffer full", "raw": wire.hex()})
            except OSError as exc:
                self._log({"t_s": now, "ev": "tx_dropped", "why": str(exc), "raw": wire.hex()})

    def _read(self, now: float) -> None:
        try:
            data = os.read(self.master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return
        if self.corrupt["rx"] and data:
            data = bytearray(data)
            if len(data) > 2:
                data[2] ^= 0x01
            data = bytes(data)
            if self.corrupt["rx"] > 0:
                self.corrupt["rx"] -= 1
        for wire in self.device.receive(data, now):
            self._queue(wire, now)

    def run(self) -> None:
        now = time.monotonic()
        for wire in self.device.power_on(now):
            self._queue(wire, now)
        while self.running:
            now = time.monotonic()
            deadlines = [now + 0.2]
            nd = self.device.next_deadline()
            if nd is not None:
                deadlines.append(nd + 1e-4)
            if self._out:
                deadlines.append(self._out[0][0])
            timeout = max(0.0, min(deadlines) - now)
            readers = self.control.readers() + ([] if self.vanished else [self.master])
            try:
                ready, _, _ = select.select(readers, [], [], timeout)
            except InterruptedError:
                continue
            now = time.monotonic()
            if not self.vanished:
                self._restore_line_speed(now)
            if not self.vanished and self.master in ready:
                self._read(now)
            self.control.service(ready)
            for wire in self.device.tick(now):
                self._queue(wire, now)
            self._flush_due(time.monotonic())
        self.close()

    def close(self) -> None:
        self._log({"t_s": time.monotonic(), "ev": "exit"})
        self.control.close()
        if not self.vanished:
            self._vanish(time.monotonic())
        self.log_file.close()


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    p = parser or argparse.ArgumentParser(prog="python -m alfs.sim.rehastim2",
                                          description="Simulated RehaStim2 (ScienceMode2 device side) on a pty.")
    p.description = ("Simulated RehaStim2: the device side of ScienceMode2 on a pty (give the printed port as "
                     "--stimulator rehastim2:PORT). Logs every command to a JSON-lines file; fault knobs on a "
                     "control socket (docs/stimulation.md).")
    p.add_argument("--log", metavar="JSONL", help="event log, one JSON object per line, kept after exit "
                                                  "(default: a file in a temporary folder removed at exit)")
    p.add_argument("--control", metavar="SOCKET", help="control socket path (default: beside the log, "
                                                       "LOG's name with .control.sock; mode 0600)")
    p.add_argument("--link", metavar="PATH", help="also make PATH a symlink to the pty")
    from alfs.cli.options import non_negative_float
    p.add_argument("--latency-ms", type=non_negative_float, default=0.0,
                   help="reply latency of the device (default 0; the real one averages < 20 ms, at most 100 ms)")
    return p


def _raise_priority() -> None:
    """A real RehaStim2 is never descheduled; this process can be, for over a second on a loaded shared
    machine (seen at a load of 10 on 2 cores). Ask for a higher priority; without the right to, go on as is."""
    try:
        os.nice(-10)
    except OSError:
        pass


def run(args) -> int:
    """Run the device until SIGTERM/SIGINT or `quit`; prints the port first (for `alfs sim-stimulator`)."""
    _raise_priority()
    log_path = Path(args.log) if args.log else None
    control_path = Path(args.control) if args.control else (control_beside(log_path) if log_path else None)
    folder = None
    if log_path is None or control_path is None:
        folder = Path(tempfile.mkdtemp(prefix="alfs-simstim-"))   # mode 0700; removed at exit
        log_path = log_path or folder / "rehastim2.jsonl"
        control_path = control_path or folder / "control.sock"
    try:
        dev = _DeviceProcess(log_path, control_path, Path(args.link) if args.link else None,
                             args.latency_ms / 1000.0)

        def _stop(*_):
            dev.running = False
        signal.signal(signal.SIGTERM, _stop)
        signal.signal(signal.SIGINT, _stop)
        print(dev.port, flush=True)
        print(f"{READY_PREFIX}port={dev.port} control={control_path} log={log_path} "
              f"watchdog_timeout_s={WATCHDOG_TIMEOUT_S}", flush=True)
        try:
            dev.run()
        except KeyboardInterrupt:
            dev.close()
    finally:
        if folder is not None:           # the temporary folder (its log, its socket) goes with the process
            shutil.rmtree(folder, ignore_errors=True)
    return 0


SOCKET_PATH_MAX = 107
"""Longest Unix socket path Linux takes (sun_path is 108 bytes with its terminating NUL)."""


def control_beside(log_path: Path) -> Path | None:
    """The control socket beside the log (``stim0.jsonl`` -> ``stim0.control.sock``), or None when that path
    is too long for a Unix socket (then a temporary folder holds it)."""
    path = log_path.with_name(log_path.stem + ".control.sock")
    if len(os.fsencode(str(path.absolute()))) > SOCKET_PATH_MAX:
        log.warning("the control socket cannot go beside %s (path over %d bytes): it goes in a temporary folder",
                    log_path, SOCKET_PATH_MAX)
        return None
    return path


def main(argv=None) -> int:
    return run(build_parser().parse_args(argv))


# -- the wrapper the tests and the demo use ----------------------------------------------------------------------
_live: set["SimulatedRehaStim2"] = set()


@atexit.register
def _stop_all() -> None:
    for sim in list(_live):
        sim.stop()


class SimulatedRehaStim2:
    """Start the simulated RehaStim2 process; `port`, `log_path`, knobs, `events()` to read its log.

    >>> with SimulatedRehaStim2() as dev:            # doctest: +SKIP
    ...     stim = RehaStim2(dev.port)                # the real client's side
    """

    def __init__(self, *, folder=None, link=None, latency_ms: float = 0.0, start_timeout_s: float = 10.0):
        self._tmp = None if folder else tempfile.TemporaryDirectory(prefix="alfs-simstim-")
        self.folder = Path(folder) if folder else Path(self._tmp.name)
        self.log_path = self.folder / "rehastim2.jsonl"
        self.control_path = self.folder / "control.sock"
        self.link = link
        self.latency_ms = latency_ms
        self.start_timeout_s = start_timeout_s
        self.port: str | None = None
        self._proc: subprocess.Popen | None = None
        self._client: ControlClient | None = None
        self._lock = threading.Lock()

    def start(self) -> "SimulatedRehaStim2":
        if self._proc is not None:
            return self
        cmd = [sys.executable, "-m", "alfs.sim.rehastim2", "--log", str(self.log_path),
               "--control", str(self.control_path), "--latency-ms", repr(float(self.latency_ms))]
        if self.link:
            cmd += ["--link", str(self.link)]
        self.stderr_path = self.folder / "device.stderr"
        with open(self.stderr_path, "w") as err:
            self._proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True,
                                          start_new_session=True)
        _live.add(self)
        ready = threading.Event()
        lines: list[str] = []

        def read():
            for line in self._proc.stdout:
                lines.append(line)
                if line.startswith(READY_PREFIX):
                    fields = dict(f.split("=", 1) for f in line[len(READY_PREFIX):].split())
                    self.port = fields["port"]
                    ready.set()
            ready.set()
        threading.Thread(target=read, daemon=True).start()
        if not ready.wait(self.start_timeout_s) or self.port is None:
            self.stop()
            err = self.stderr_path.read_text() if self.stderr_path.exists() else ""
            raise LinkError(f"the simulated RehaStim2 did not start within {self.start_timeout_s} s"
                            + (f": {err.strip()}" if err else ""))
        self._client = ControlClient(self.control_path, who="simulated RehaStim2")
        return self

    def command(self, line: str) -> str:
        if self._client is None:
            raise LinkError("the simulated RehaStim2 is not running")
        with self._lock:
            return self._client.command(line)

    def state(self) -> dict:
        return json.loads(self.command("state"))

    def events(self, ev: str | None = None) -> list[dict]:
        """Everything logged so far (or only the events named `ev`)."""
        out = []
        try:
            text = self.log_path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return out
        for line in text.splitlines():
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except ValueError:
                continue   # a line being written
            if ev is None or rec.get("ev") == ev:
                out.append(rec)
        return out

    def wait_for(self, predicate, timeout_s: float = 5.0, poll_s: float = 0.01):
        """Poll the log until `predicate(events)` is truthy; returns its value or raises TimeoutError."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = predicate(self.events())
            if value:
                return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"simulated RehaStim2: condition not met within {timeout_s} s")
            time.sleep(poll_s)

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> None:
        proc = self._proc
        if proc is None:
            return
        try:
            if proc.poll() is None:
                try:
                    if self._client is not None:
                        self._client.command("quit")
                except (OSError, LinkError, ConfigError):
                    proc.terminate()
                try:
                    proc.wait(timeout_s)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        finally:
            if self._client is not None:
                self._client.close()
                self._client = None
            if proc.stdout is not None:
                proc.stdout.close()
            self._proc = None
            _live.discard(self)

    def cleanup(self) -> None:
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "SimulatedRehaStim2":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.cleanup()


if __name__ == "__main__":
    sys.exit(main())
