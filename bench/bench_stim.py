"""Stimulation benchmarks (issue 9), RehaStim2 path; the CANopen figures are in bench_stim_canopen.py.

1. Cost of one governed command: `Governor.command` alone (mapping, caps, ramp, slew, quantisation,
   hand-off to the writer), and + the RehaStim2 driver's encode (pysciencemode Channel objects and the
   StartChannelListMode packet, no I/O); side by side with pysciencemode's own update call
   (`start_stimulation(upd_list_channels=...)`, which writes and waits for the ack) and with the
   driver's full `_write` (the same plus the reply checks), both against the simulated RehaStim2.
2. Time from a fault to zero at the simulated RehaStim2: from the injection (the knob's time in the device's
   own log, the host's last command, the call or the signal sent: never later than the fault) to the first
   output of the device's log that is zero for good (nothing non-zero after it until the re-arm); the device
   logs CLOCK_MONOTONIC, shared with this process. One row per fault kind the governor handles that can be
   injected against a RehaStim2: p50/p99/max over N injections (default 200; 20 where each injection needs a
   new process or waits for the device's own 1.2 s watchdog), beside its limit (host-detected faults 100 ms;
   a vanished port: the device's watchdog 1.2 s + 20 ms, docs/safety.md; a device that refuses every stop:
   the host's 100 ms to stop sending + that watchdog).

Run: .venv/bin/python bench/bench_stim.py [--faults 200] [--slow-faults 20] [--quick]

The fault-table helpers (`FaultResult`, `Outputs`, `ControlLoop`, `run_kind`) are shared with
bench_stim_canopen.py.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Callable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "host"))

from alfs.sim.rehastim2 import SimulatedRehaStim2  # noqa: E402
from alfs.sim.rehastim2_device import WATCHDOG_TIMEOUT_S  # noqa: E402
from alfs.stim.faults import FaultKind  # noqa: E402
from alfs.stim.governor import Governor, GovernorState  # noqa: E402
from alfs.stim.profile import load_profile  # noqa: E402
from alfs.stim.rehastim2 import DEFAULT_ACK_TIMEOUT_S, RehaStim2  # noqa: E402
from alfs.stim.sim import SimStimulator  # noqa: E402

PROFILE = ROOT / "profiles" / "sim_participant.toml"
HOST_PROCESS = ROOT / "host" / "tests" / "stim" / "stim_host_process.py"   # a governed host to send signals to
MUSCLES = ("AD", "PD", "PM", "LBB", "LOTB", "LATB")
HOST_LIMIT_MS = 100.0                      # host-detected faults (issue 12's budget, docs/safety.md)
DEVICE_MARGIN_MS = 20.0                    # the simulated device's own scheduling (docs/safety.md)


def pct(values, q):
    values = sorted(values)
    if not values:
        return float("nan")
    k = (len(values) - 1) * q / 100.0
    lo, hi = math.floor(k), math.ceil(k)
    return values[lo] + (values[hi] - values[lo]) * (k - lo)


def row(name, values_s, unit=1e6, label="us"):
    v = [x * unit for x in values_s]
    return f"{name:<58s} {pct(v, 50):10.1f} {pct(v, 99):10.1f} {label}  (n={len(v)})"


class LogTail:
    """Reads the simulated device's JSON-lines log incrementally."""

    def __init__(self, path: Path):
        self.path, self.offset, self.buf = path, 0, ""

    def new(self):
        with open(self.path, encoding="utf-8") as f:
            f.seek(self.offset)
            chunk = f.read()
            self.offset = f.tell()
        self.buf += chunk
        lines = self.buf.split("\n")
        self.buf = lines.pop()
        return [json.loads(line) for line in lines if line.strip()]


def acts(k):
    t = k * 0.011
    return {m: 0.5 + 0.4 * math.sin(2 * math.pi * (0.8 * t + i / 6)) for i, m in enumerate(MUSCLES)}


def fault_acts(k):
    """Activations for the fault runs: every channel well above the dead band, and every tick differs from
    the previous one (+-0.04), so that every command is written (RehaStim2's hold_s skips unchanged ones) and
    an injected device fault meets the next write within one tick."""
    t = k * 0.011
    return {m: 0.5 + 0.3 * math.sin(2 * math.pi * (0.8 * t + i / 6)) + 0.04 * (k % 2) for i, m in enumerate(MUSCLES)}


def fault_profile():
    """The simulated participant's profile without the start ramp and slew limit: stimulating at once."""
    return dataclasses.replace(load_profile(PROFILE), ramp_s=0.0, slew_ma_per_s=1e6)


# -- 1. cost per command -----------------------------------------------------------------------------------
def bench_command_cost(n: int, dev: SimulatedRehaStim2) -> list[str]:
    out = []
    profile = load_profile(PROFILE)
    gov = Governor(profile, SimStimulator(), threads=False, install_exit_handlers=False)
    gov.open()
    gov.arm("bench")
    t_gov = []
    for k in range(n):
        a = acts(k)
        t0 = time.perf_counter()
        gov.command(a, 0.0)
        t_gov.append(time.perf_counter() - t0)
        gov._slot = None
    gov.close()
    out.append(row("Governor.command (6 channels, no I/O)", t_gov))

    from pysciencemode import Channel, Device, Modes
    drv = RehaStim2(dev.port, ack_timeout_s=1.0)
    gov = Governor(profile, drv, threads=False, install_exit_handlers=False)
    gov.open()
    gov.arm("bench")
    client = drv._client
    t_enc, t_both = [], []
    for k in range(n):
        a = acts(k)
        t0 = time.perf_counter()
        cmd = gov.command(a, 0.0)
        t1 = time.perf_counter()
        chans = [Channel(mode=Modes.SINGLE, no_channel=s.channel, amplitude=int(s.current_ma),
                         pulse_width=int(s.pulse_width_us), device_type=Device.Rehastim2) for s in cmd.governed]
        client.set_stimulation_signal(chans)
        client._packet_start_stimulation()
        t2 = time.perf_counter()
        t_enc.append(t2 - t1)
        t_both.append(t2 - t0)
        gov._slot = None
    out.append(row("RehaStim2 encode (pysciencemode Channels + packet)", t_enc))
    out.append(row("Governor.command + RehaStim2 encode", t_both))

    # baselines with I/O: pysciencemode's own update call, then the driver's _write (same + checks)
    t_psm, t_write = [], []
    for k in range(n):
        cmd = gov.command(acts(k), 0.0)
        gov._slot = None
        chans = [Channel(mode=Modes.SINGLE, no_channel=s.channel, amplitude=int(s.current_ma),
                         pulse_width=int(s.pulse_width_us), device_type=Device.Rehastim2) for s in cmd.governed]
        with drv._call_lock:              # the driver's idle poll must not take this call's ack
            drv._deadline = time.monotonic() + 2.0
            t0 = time.perf_counter()
            client.start_stimulation(upd_list_channels=chans)
            t_psm.append(time.perf_counter() - t0)
            drv._deadline = None
        drv._take_replies()
        time.sleep(0.002)
        t0 = time.perf_counter()
        drv._write(cmd.governed)
        t_write.append(time.perf_counter() - t0)
        time.sleep(0.002)
    gov.close()
    out.append(row("baseline: pysciencemode start_stimulation (write + ack)", t_psm))
    out.append(row("driver _write (write + ack + reply checks)", t_write))
    out.append(f"{'ratio governor+encode / pysciencemode update (p50)':<58s} "
               f"{pct(t_both, 50) / pct(t_psm, 50):10.3f}")
    return out


# -- 2. fault -> zero at the device: helpers shared with bench_stim_canopen.py --------------------------------
FAULT_HEADER = (f"{'kind':<46s} {'N':>4s} {'p50_ms':>8s} {'p99_ms':>8s} {'max_ms':>8s} {'limit_ms':>8s}  "
                f"notes (governor faults latched: count)")


@dataclasses.dataclass
class FaultResult:
    """One row of the fault table: injection -> zero for good at the device, in s."""

    kind: str
    limit_ms: float
    asked: int
    values_s: list = dataclasses.field(default_factory=list)
    never_zero: int = 0          # injected, and the device's output never went to zero (product bug)
    skipped: int = 0             # could not get the device stimulating (or set up) before the injection
    faults: Counter = dataclasses.field(default_factory=Counter)
    notes: list = dataclasses.field(default_factory=list)

    def add(self, dt_s: float | None, faults: str) -> None:
        self.faults[faults] += 1
        if dt_s is None:
            self.never_zero += 1
        else:
            self.values_s.append(dt_s)

    def line(self) -> str:
        v = [x * 1e3 for x in self.values_s]
        over = sum(1 for x in v if x > self.limit_ms)
        notes = []
        if len(v) != self.asked:
            notes.append(f"of {self.asked} injected")
        if self.never_zero:
            notes.append(f"NEVER ZERO at the device in {self.never_zero}")
        if over:
            notes.append(f"OVER THE LIMIT in {over}")
        if self.skipped:
            notes.append(f"skipped {self.skipped} (not stimulating before the injection)")
        notes += self.notes
        notes.append(", ".join(f"{k}: {c}" for k, c in self.faults.most_common()))
        fmt = (lambda x: f"{x:8.1f}") if v else (lambda x: f"{'-':>8s}")
        return (f"{self.kind:<46s} {len(v):>4d} {fmt(pct(v, 50))} {fmt(pct(v, 99))} {fmt(max(v) if v else 0)} "
                f"{self.limit_ms:8.0f}  {'; '.join(n for n in notes if n)}")


class Outputs:
    """The output changes a simulated device logged, (t, on) in order; `parse(event)` gives (t, on) for an
    output event, else None; knob events' times are kept too (`knob_key`: the event name of a knob)."""

    def __init__(self, new_events: Callable[[], list], parse: Callable[[dict], tuple | None],
                 time_key: str = "t_s"):
        self._new, self._parse, self._tk = new_events, parse, time_key
        self.changes: list[tuple[float, bool]] = []
        self.knobs: list[float] = []

    def poll(self) -> None:
        for e in self._new():
            p = self._parse(e)
            if p is not None:
                self.changes.append(p)
            elif e.get("ev") == "knob":
                self.knobs.append(e[self._tk])
        if len(self.changes) > 20000:
            del self.changes[:-2000]
        if len(self.knobs) > 1000:
            del self.knobs[:-100]

    def knob_time_after(self, t0: float, timeout_s: float = 1.0) -> float:
        """The device's own time of the first knob it logged at or after host time `t0` (t0 if none)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.poll()
            later = [t for t in self.knobs if t >= t0]
            if later:
                return later[0]
            time.sleep(0.0005)
        return t0

    def on_after(self, t: float, timeout_s: float = 3.0) -> bool:
        """True once the device logged a non-zero output at or after `t`."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.poll()
            if any(on and tc >= t for tc, on in self.changes):
                del self.changes[:-20]          # what zero_for_good scans: from just before the injection
                return True
            time.sleep(0.001)
        return False

    def zero_for_good(self, t_inj: float, done: Callable[[], bool], timeout_s: float,
                      settle_s: float = 0.05) -> float | None:
        """The time from `t_inj` to the first zero at or after it with nothing non-zero after it, read until
        `done()` (the governor latched its fault) and `settle_s` more; None if the output never went to zero."""
        deadline = time.monotonic() + timeout_s
        seen_at = None
        while True:
            self.poll()
            before = [on for tc, on in self.changes if tc < t_inj]
            zero_t = t_inj if (before and not before[-1]) else None      # already zero at the injection
            for tc, on in self.changes:
                if tc < t_inj:
                    continue
                if on:
                    zero_t = None
                elif zero_t is None:
                    zero_t = tc
            now = time.monotonic()
            if zero_t is not None and done():
                seen_at = seen_at or now
                if now - seen_at >= settle_s:
                    return zero_t - t_inj
            else:
                seen_at = None
            if now >= deadline:
                return None if zero_t is None else zero_t - t_inj
            time.sleep(0.001)


class ControlLoop:
    """The session's control loop in a thread: `gov.command(acts(k))` every `tick_s` while started.
    `stop()` pauses it and returns the time of its last command; `in_loop(fn)` runs `fn` in the loop thread at
    its next tick and returns the time just before."""

    def __init__(self, gov: Governor, activations=fault_acts, tick_s: float = 0.011):
        self.gov, self.acts, self.tick_s = gov, activations, tick_s
        self._run_ev, self._idle, self._end = threading.Event(), threading.Event(), threading.Event()
        self._lock = threading.Lock()
        self._pending = None
        self._done = threading.Event()
        self.t_last = None
        self.t_call = None
        self._thread = threading.Thread(target=self._run, name="bench-control-loop", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        k = 0
        while not self._end.is_set():
            if not self._run_ev.is_set():
                self._idle.set()
                self._run_ev.wait(0.05)
                continue
            self._idle.clear()
            with self._lock:
                fn, self._pending = self._pending, None
            t = time.monotonic()
            if fn is not None:
                self.t_call = t
                try:
                    fn()
                finally:
                    self._done.set()
            else:
                self.t_last = t
                self.gov.command(self.acts(k), t)
            k += 1
            time.sleep(self.tick_s)

    def start(self) -> None:
        self._run_ev.set()

    def stop(self) -> float | None:
        self._run_ev.clear()
        self._idle.wait(2.0)
        return self.t_last

    def in_loop(self, fn) -> float:
        self._done.clear()
        with self._lock:
            self._pending = fn
        self._done.wait(2.0)
        return self.t_call

    def close(self) -> None:
        self._end.set()
        self._run_ev.set()
        self._thread.join(2.0)


def fault_names(gov: Governor) -> str:
    return "+".join(f.kind.value for f in gov.faults) or "no governor fault"


def ensure_stimulating(gov: Governor, loop: ControlLoop, outputs: Outputs, timeout_s: float = 3.0) -> bool:
    """(Re-)arm if needed, run the loop, and wait until the device logs a non-zero output after the arm."""
    if gov.state is not GovernorState.armed:
        for _ in range(5):
            try:
                gov.arm("bench: re-arm after an injected fault")
                break
            except Exception:  # noqa: BLE001 - a device still recovering: try again
                time.sleep(0.3)
        else:
            return False
    t_arm = time.monotonic()
    loop.start()
    return outputs.on_after(t_arm, timeout_s)


def run_kind(res: FaultResult, gov: Governor, loop: ControlLoop, outputs: Outputs, inject: Callable[[int], float],
             undo: Callable[[], None] | None = None, timeout_s: float | None = None) -> FaultResult:
    """`res.asked` injections on one running governor: stimulating, `inject(i)` (returns its time), zero for
    good at the device, `undo()`, re-arm."""
    timeout_s = timeout_s or 3 * res.limit_ms / 1e3 + 1.0
    for i in range(res.asked):
        if not ensure_stimulating(gov, loop, outputs):
            res.skipped += 1
            loop.stop()
            continue
        t_inj = inject(i)
        dt = outputs.zero_for_good(t_inj, lambda: gov.state is GovernorState.fault, timeout_s)
        res.add(dt, fault_names(gov))
        if undo is not None:
            undo()
    loop.stop()
    return res


INVALID_INPUTS = (float("nan"), -0.2, 1.5, float("inf"))


def _boom():
    raise RuntimeError("bench: exception injected in a control-loop thread")


def host_side_kinds(gov: Governor, loop: ControlLoop, n: int) -> list[tuple]:
    """The faults injected on the host's side, the same on any stimulator: (name, limit_ms, N, inject, undo)."""

    def exception(i):
        t = time.monotonic()
        th = threading.Thread(target=_boom, name="control-loop")     # the governor's threading.excepthook
        th.start()
        th.join()
        return t

    return [
        ("operator_stop (fault() from the loop)", HOST_LIMIT_MS, n,
         lambda i: loop.in_loop(lambda: gov.fault(FaultKind.operator_stop, "bench: stop key")), None),
        ("invalid_command (NaN/-0.2/1.5/inf in turn)", HOST_LIMIT_MS, n,
         lambda i: loop.in_loop(lambda: gov.command({"AD": INVALID_INPUTS[i % len(INVALID_INPUTS)]},
                                                    time.monotonic())), None),
        ("watchdog (loop stops; from its last command)", HOST_LIMIT_MS, n, lambda i: loop.stop(), None),
        ("exception (uncaught, in a loop thread)", HOST_LIMIT_MS, n, exception, None),
    ]


# -- 2. RehaStim2 ----------------------------------------------------------------------------------------------
def rehastim2_outputs(dev: SimulatedRehaStim2) -> Outputs:
    tail = LogTail(dev.log_path)
    return Outputs(tail.new, lambda e: (e["t_s"], bool(e["stimulating"])) if e.get("ev") == "output" else None)


def quiet_thread_exceptions() -> None:
    """The injected exceptions must reach the governor's hook, not print 200 tracebacks: the governor chains
    to the hook installed before its own."""
    threading.excepthook = lambda args: None


def bench_fault_to_zero(n: int, n_slow: int) -> list[FaultResult]:
    profile = fault_profile()
    dev_limit_ms = WATCHDOG_TIMEOUT_S * 1e3 + DEVICE_MARGIN_MS
    results: list[FaultResult] = []
    quiet_thread_exceptions()
    with SimulatedRehaStim2() as dev:
        outputs = rehastim2_outputs(dev)
        drv = RehaStim2(dev.port)                      # the product's default reply timeout
        gov = Governor(profile, drv)                   # exit hooks installed: the `exception` path needs them
        gov.open()
        loop = ControlLoop(gov)

        def knob(line):
            def inject(i):
                t0 = time.monotonic()
                dev.command(line)
                return outputs.knob_time_after(t0)
            return inject

        def clear():
            dev.command("clear")

        kinds = host_side_kinds(gov, loop, n) + [
            ("stimulator_nack (error -2 reply)", HOST_LIMIT_MS, n, knob("error -2 1"), clear),
            ("stimulator_nack (corrupt rx: transfer error)", HOST_LIMIT_MS, n, knob("corrupt rx 1"), clear),
            ("stimulator_error (stim-error -2, electrode)", HOST_LIMIT_MS, n, knob("stim-error -2"), None),
            ("stimulator_corrupt (corrupt tx: bad checksum)", HOST_LIMIT_MS, n, knob("corrupt tx 1"), clear),
            ("stimulator_silent (silent on)", HOST_LIMIT_MS, n, knob("silent on"), clear),
            (f"stimulator_silent (replies {DEFAULT_ACK_TIMEOUT_S * 1e3 + 40:.0f} ms late)", HOST_LIMIT_MS, n,
             knob(f"delay {DEFAULT_ACK_TIMEOUT_S * 1e3 + 40:.0f}"), clear),
            # the device refuses the stops too: the host stops sending (within its 100 ms), then the device's
            # own watchdog ends the output 1.2 s after the last packet it received
            ("stop_unconfirmed (every command refused)", HOST_LIMIT_MS + dev_limit_ms, n_slow,
             knob("error -2 100"), clear),
        ]
        for name, limit_ms, count, inject, undo in kinds:
            res = run_kind(FaultResult(name, limit_ms, count), gov, loop, outputs, inject, undo)
            results.append(res)
            print(res.line(), flush=True)
        loop.close()
        gov.close()
    for run in (lambda: bench_port_gone(n_slow, profile, dev_limit_ms), lambda: bench_signal(n_slow)):
        res = run()
        results.append(res)
        print(res.line(), flush=True)
    return results


def bench_port_gone(n: int, profile, limit_ms: float) -> FaultResult:
    """The device vanishes (USB pulled): a new device process each time; the zero is the device's own watchdog."""
    res = FaultResult("port_gone (vanish; device's own 1.2 s watchdog)", limit_ms, n)
    for i in range(n):
        with SimulatedRehaStim2() as dev:
            outputs = rehastim2_outputs(dev)
            gov = Governor(profile, RehaStim2(dev.port), install_exit_handlers=False)
            try:
                gov.open()
                loop = ControlLoop(gov)
                if not ensure_stimulating(gov, loop, outputs):
                    res.skipped += 1
                else:
                    t0 = time.monotonic()
                    dev.command("vanish")
                    t_inj = outputs.knob_time_after(t0)
                    dt = outputs.zero_for_good(t_inj, lambda: gov.state is GovernorState.fault,
                                               3 * limit_ms / 1e3 + 1.0)
                    res.add(dt, fault_names(gov))
                loop.close()
            finally:
                gov.close()
    return res


def bench_signal(n: int) -> FaultResult:
    """SIGTERM to a governed host process (host/tests/stim/stim_host_process.py): its handler zeroes."""
    res = FaultResult("signal (SIGTERM to the host process)", HOST_LIMIT_MS, n)
    env = dict(os.environ, PYTHONPATH=str(ROOT / "host") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with SimulatedRehaStim2() as dev:
        outputs = rehastim2_outputs(dev)
        for i in range(n):
            host = subprocess.Popen([sys.executable, str(HOST_PROCESS), dev.port, "wait", repr(DEFAULT_ACK_TIMEOUT_S)],
                                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
            try:
                line = host.stdout.readline().strip()       # STIMULATING: the device acknowledged non-zero
                if line != "STIMULATING":
                    res.skipped += 1
                    continue
                outputs.poll()
                sigterm_to_zero(host, outputs, res)
            finally:
                reap(host)
    return res


def sigterm_to_zero(host, outputs, res) -> None:
    """SIGTERM to a stimulating host process; the time to zero for good at the device goes into ``res``."""
    t_inj = time.monotonic()
    host.send_signal(signal.SIGTERM)
    dt = outputs.zero_for_good(t_inj, lambda: host.poll() is not None, 3.0)
    res.add(dt, f"exit code {host.wait(5)}")


def reap(host) -> None:
    """A host process still running is killed; its pipe closed."""
    if host.poll() is None:
        host.kill()
        host.wait()
    host.stdout.close()


def main(argv=None) -> int:
    import logging
    logging.disable(logging.CRITICAL)      # every injected fault would print its operator message
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faults", type=int, default=200, help="faults injected per kind (default 200)")
    ap.add_argument("--slow-faults", type=int, default=20,
                    help="injections of the kinds that need a new process or wait for the device's own 1.2 s "
                         "watchdog (port_gone, signal, stop_unconfirmed; default 20)")
    ap.add_argument("--commands", type=int, default=2000, help="commands timed (default 2000)")
    ap.add_argument("--quick", action="store_true", help="a check in about a minute: 200 commands, 5 faults "
                                                         "per kind, 2 of the slow kinds")
    args = ap.parse_args(argv)
    if args.quick:
        args.commands, args.faults, args.slow_faults = 200, 5, 2
    print(f"1. Cost per governed command (p50, p99)\n{'':58s} {'p50':>10s} {'p99':>10s}")
    with SimulatedRehaStim2() as dev:
        for line in bench_command_cost(args.commands, dev):
            print(line, flush=True)
    print(f"\n2. Time from a fault to zero at the simulated RehaStim2 (from the injection, the device's own log; "
          f"N per kind = {args.faults}, slow kinds {args.slow_faults})")
    print(FAULT_HEADER, flush=True)
    bench_fault_to_zero(args.faults, args.slow_faults)
    return 0


if __name__ == "__main__":
    sys.exit(main())
