"""Run `alfs session` as a person does, on the simulated devices, for the tests of the operator's side.

`Rig` starts the simulated ALFS (the product firmware on the simulated Uno, paced to real time, its load
profile a CSV of pushes) and the simulated RehaStim2 (its own process on a pty, through the real driver),
writes a session file naming them, and runs the `alfs` command in a child process with the keys on a pipe
or a pseudo-terminal. The simulated RehaStim2's own log (JSON lines, CLOCK_MONOTONIC like this process)
is the reference for what the device was told and when, never the session's view of it.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from alfs.session.sim_cycle import CycleSchedule
from alfs.sim.rehastim2 import SimulatedRehaStim2
from alfs.sim.sensor import REPO_ROOT, SimulatedSensor

PROFILE = REPO_ROOT / "profiles" / "sim_participant.toml"
RECORD = REPO_ROOT / "calibration" / "records" / "sim-default_example.json"
ALFS = Path(sys.executable).with_name("alfs")
SLACK_S = 0.4
"""Scheduling slack of a loaded, shared machine on top of a specified time (as the stimulation tests)."""


def write_pushes(path, control, segments) -> Path:
    """A load profile CSV from `segments`: ("rest", s), ("load", s, tangential_n, radial_n) or
    ("pushes", n_cycles) at the reference cycle's period (the simulated person's propulsion)."""
    rows = [("t_s", "tangential_n", "radial_n")]
    t = 0.0
    for seg in segments:
        if seg[0] == "rest":
            rows += [(t, 0.0, 0.0), (t + seg[1], 0.0, 0.0)]
            t += seg[1]
        elif seg[0] == "load":
            rows += [(t, seg[2], seg[3]), (t + seg[1], seg[2], seg[3])]
            t += seg[1]
        elif seg[0] == "pushes":
            sched = CycleSchedule.steady(control.period_s, seg[1], rest_s=0.0)
            ts = [i * 0.002 for i in range(int(sched.end_s / 0.002))]
            ft, fr = sched.forces_at(control.cycle, ts)
            rows += [(t + a, float(b), float(c)) for a, b, c in zip(ts, ft, fr)]
            t += sched.end_s
        else:
            raise ValueError(seg)
    rows.append((t + 0.002, 0.0, 0.0))
    rows.append((t + 600.0, 0.0, 0.0))
    with open(path, "w") as fh:
        fh.write("\n".join(",".join(f"{x:.4f}" if isinstance(x, float) else str(x) for x in r) for r in rows) + "\n")
    return Path(path)


class Child:
    """The `alfs` child process: its output lines collected by a thread, keys written to its stdin."""

    def __init__(self, proc: subprocess.Popen, keys_fd: int | None = None):
        self.proc = proc
        self.keys_fd = keys_fd
        self.lines: list[str] = []
        self.err_lines: list[str] = []
        self._threads = [threading.Thread(target=self._pump, args=(proc.stdout, self.lines), daemon=True),
                         threading.Thread(target=self._pump, args=(proc.stderr, self.err_lines), daemon=True)]
        for t in self._threads:
            t.start()

    @staticmethod
    def _pump(stream, out):
        for line in iter(stream.readline, ""):
            out.append(line.rstrip("\n"))

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    @property
    def err(self) -> str:
        return "\n".join(self.err_lines)

    def wait_line(self, text: str, timeout_s: float = 30.0) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in list(self.lines) + list(self.err_lines):
                if text in line:
                    return line
            if self.proc.poll() is not None:
                time.sleep(0.2)
                for line in list(self.lines) + list(self.err_lines):
                    if text in line:
                        return line
                break
            time.sleep(0.02)
        raise AssertionError(f"no line with {text!r} within {timeout_s} s (exit {self.proc.poll()}); "
                             f"stdout:\n{self.text[-3000:]}\nstderr:\n{self.err[-3000:]}")

    def key(self, word: str) -> None:
        """One key: a line on a pipe, a single byte on a terminal."""
        if self.keys_fd is not None:
            os.write(self.keys_fd, word.encode())
        else:
            self.proc.stdin.write(word + "\n")
            self.proc.stdin.flush()

    def close_keys(self) -> None:
        self.proc.stdin.close()

    def wait(self, timeout_s: float = 30.0) -> int:
        rc = self.proc.wait(timeout_s)
        for t in self._threads:
            t.join(5)
        return rc

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


class Rig:
    """The simulated devices and a session file naming them (module docstring)."""

    def __init__(self, tmp_path: Path, tables_dir: Path, *, pushes_csv=None, vcc_v: float = 5.0,
                 profile: Path = PROFILE, extra: str = ""):
        self.tmp = Path(tmp_path)
        self.tables_dir = tables_dir
        self.pushes_csv = pushes_csv
        self.vcc_v = vcc_v
        self.profile = profile
        self.extra = extra
        self.sensor = None
        self.device = None
        self.children: list[Child] = []

    def __enter__(self) -> "Rig":
        self.sensor = SimulatedSensor(realtime=True, hold=True, profile_csv=self.pushes_csv, vcc_v=self.vcc_v)
        self.sensor.start()
        (self.tmp / "device").mkdir(exist_ok=True)
        self.device = SimulatedRehaStim2(folder=self.tmp / "device").start()
        self.session_file = self.write_session(self.sensor.port, f"rehastim2:{self.device.port}")
        return self

    def write_session(self, port: str, stimulator: str, name: str = "s.toml") -> Path:
        path = self.tmp / name
        path.write_text(f"""format = "alfs-session"
version = 1
[sensor]
port = "{port}"
calibration = "{RECORD}"
[control]
fusion = "full"
[emg]
enabled = false
[tables]
cache_dir = "{self.tables_dir}"
[stimulation]
profile = "{self.profile}"
stimulator = "{stimulator}"
{self.extra}""")
        return path

    def run(self, *args, record: str = "r.h5", tty: bool = False, preexec_fn=None, own_group: bool = False,
            session_file: Path | None = None) -> Child:
        """Start `alfs session --session FILE --plain --record TMP/record ARGS` and release the board."""
        cmd = [str(ALFS), "session", "--session", str(session_file or self.session_file), "--plain",
               "--record", str(self.tmp / record), *args]
        env = dict(os.environ, LSLAPICFG=str(REPO_ROOT / "hil_tests" / "lsl_loopback.cfg"))
        keys_fd = None
        if tty:
            master, slave = os.openpty()
            stdin = slave
            keys_fd = master
        else:
            stdin = subprocess.PIPE
        proc = subprocess.Popen(cmd, stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env, preexec_fn=preexec_fn, process_group=0 if own_group else None)
        if tty:
            os.close(slave)
        child = Child(proc, keys_fd)
        self.children.append(child)
        self.sensor.release()
        return child

    # -- the device's own log ---------------------------------------------------------------------------------
    def outputs(self) -> list[dict]:
        return [e for e in self.device.events("output")]

    def wait_stimulating(self, timeout_s: float = 40.0) -> dict:
        """The first output event of the device that stimulates (some channel above 0 mA)."""
        return self.device.wait_for(lambda ev: next((e for e in ev if e["ev"] == "output" and e["stimulating"]),
                                                    None), timeout_s=timeout_s)

    def stopped_after(self, t_s: float, wait_s: float = 3.0) -> dict | None:
        """The first output event at or after `t_s` that is not stimulating (waits for the device's log)."""
        def find(events):
            return next((e for e in events if e["ev"] == "output" and e["t_s"] >= t_s - 1e-6
                         and not e["stimulating"]), None)
        try:
            return self.device.wait_for(find, timeout_s=wait_s)
        except TimeoutError:
            return None

    def stimulating_between(self, t0_s: float, t1_s: float) -> list[dict]:
        return [e for e in self.outputs() if e["stimulating"] and t0_s <= e["t_s"] <= t1_s]

    def __exit__(self, *exc):
        for c in self.children:
            c.kill()
            if c.keys_fd is not None:
                try:
                    os.close(c.keys_fd)
                except OSError:
                    pass
        if self.device is not None:
            self.device.cleanup()
        if self.sensor is not None:
            self.sensor.stop()
