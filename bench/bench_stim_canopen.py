#!/usr/bin/env python3
"""CANopen stimulator: cost per command and time from a fault to zero at the simulated node.

1. Cost of one command (driver checks + encode + send of the RPDOs for 6 channels), p50/p99 in us,
   side by side with the baselines: canopen's own PDO path (set the 5 mapped variables of each
   RPDO through the EDS mapping, then `PdoMap.transmit()`), and a bare `Network.send_message` of
   pre-packed bytes (the floor). On python-can's virtual bus (in process) and on the slcan
   interface over the pty of the simulated adapter (node in another process).
   Beside them, the governed command: `Governor.command` + the driver's encode (checks, RPDO bytes; no send).
2. Time from a fault to zero at the simulated node (node in another process, host on slcan; both clocks
   CLOCK_MONOTONIC): from the injection (the knob's node time, the host's last command, the call or the
   signal sent) to the first change of the node's output stage to all zero that stays zero until the re-arm.
   One row per fault kind the governor handles that can be injected against the CANopen node: operator stop,
   invalid command, watchdog, exception, EMCY, node silence, node heartbeat missing, node bus-off, host
   adapter bus-off, host heartbeat loss, node replies late and spoiled bytes from the adapter (where the
   simulated node has those knobs), adapter vanishing (port_gone; a new node process each time) and
   SIGTERM to a governed host process (signal); p50/p99/max over N injections (default 200; 20 for the kinds
   that need a new process), beside its limit (host-detected 100 ms; the node's own consumer 100 ms + 20 ms).
   Baseline: the one-way latency of any frame host -> node on the same path (RPDO sent -> logged).
   The table and its helpers are bench_stim.py's.

Prints figures; it does not pass or fail. Run: .venv/bin/python bench/bench_stim_canopen.py [--n 200] [--n-slow 20] [--quick]
"""
import argparse
import logging
import os
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_stim import (DEVICE_MARGIN_MS, HOST_LIMIT_MS, ControlLoop, FaultResult, FAULT_HEADER,  # noqa: E402
                        Outputs, ensure_stimulating, fault_acts, fault_names, fault_profile, host_side_kinds,
                        quiet_thread_exceptions, reap, run_kind, sigterm_to_zero)

from alfs.sim.canopen_node import KNOBS as NODE_KNOBS, LogFollower, NodeProcess, SimulatedCanopenNode
from alfs.errors import StimulatorError
from alfs.stim import canopen_profile as P
from alfs.stim.canopen_driver import CanopenStimulator, parse_spec
from alfs.stim.governor import Governor, GovernorState
from alfs.stim.profile import load_profile
from alfs.stim.stimulator import Setpoint

CHANNELS = [1, 2, 3, 4, 5, 6]
FREQUENCY_HZ = 40.0


def pct(values_s, scale=1e6):
    a = np.asarray(values_s) * scale
    return np.percentile(a, 50), np.percentile(a, 99)


def row(name, values_s, unit="us", scale=1e6, extra=""):
    if not values_s:
        print(f"  {name:<58} {'-':>9} {'-':>9} {unit}  (n=0)")
        return
    p50, p99 = pct(values_s, scale)
    print(f"  {name:<58} {p50:9.1f} {p99:9.1f} {unit}  (n={len(values_s)}){extra}")


def setpoints(i):
    return [Setpoint(c, round(10.0 + (i + c) % 50 * 0.1, 1), 300) for c in CHANNELS]


PACE_S = 0.005      # one command per 5 ms (200 Hz, above any control rate; 600 frames/s on the bus)


FAULTS_DURING_COMMANDS = []


def time_commands(drv, n):
    """`_write` timed; a fault during the run (an overloaded machine starving the heartbeat) is counted,
    the driver re-enabled as the governor would, and that command left out."""
    out = []
    for i in range(n):
        sps = setpoints(i)
        t0 = time.perf_counter()
        try:
            drv._write(sps)
        except StimulatorError as exc:
            FAULTS_DURING_COMMANDS.append(str(exc))
            drv.stop()
            drv._reenable(FREQUENCY_HZ, CHANNELS)
            continue
        out.append(time.perf_counter() - t0)
        time.sleep(PACE_S)
    return out


def time_canopen_pdo(drv, n):
    """Baseline: canopen's own RPDO path (EDS mapping) for the same 3 RPDOs."""
    import canopen

    node = canopen.RemoteNode(drv.node_id, P.load_od(drv.node_id))
    drv._network.add_node(node)
    node.rpdo.read(from_od=True)
    maps = [node.rpdo.map[k] for k in drv._pdos]
    out = []
    for i in range(n):
        raw = {sp.channel: (P.current_to_raw(sp.current_ma), P.pulse_width_to_raw(sp.pulse_width_us))
               for sp in setpoints(i)}
        t0 = time.perf_counter()
        for k, pdo_map in zip(drv._pdos, maps):
            a, b = P.channels_of_rpdo(k)
            values = (i & 0xFF, raw[a][0], raw[a][1], raw[b][0], raw[b][1])
            for var, value in zip(pdo_map.map, values):
                var.raw = value
            pdo_map.transmit()
        out.append(time.perf_counter() - t0)
        time.sleep(PACE_S)
    del drv._network[drv.node_id]
    drv._network.add_node(drv._node)   # give the node id back to the driver's RemoteNode
    return out


def time_bare_send(drv, n):
    payloads = [(P.cob_rpdo(k, drv.node_id), P.encode_rpdo(0, (100, 150), (100, 150))) for k in drv._pdos]
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        for cob, data in payloads:
            drv._network.send_message(cob, data)
        out.append(time.perf_counter() - t0)
        time.sleep(PACE_S)
    return out


PROFILE = Path(__file__).resolve().parents[1] / "profiles" / "sim_participant.toml"


def time_governed(gov, drv, n):
    """`Governor.command` alone and + the driver's encode (`_encode`, `encode_rpdo` per RPDO), untimed `_write`
    of the result after each, so that the node's setpoint deadline stays fed."""
    gov.arm("bench")
    t_gov, t_both, not_armed = [], [], 0
    for i in range(n):
        a = fault_acts(i)
        t0 = time.perf_counter()
        cmd = gov.command(a, 0.0)
        t1 = time.perf_counter()
        raw = drv._encode(cmd.governed)
        frames = [P.encode_rpdo(i & 0xFF, raw.get(P.channels_of_rpdo(k)[0], (0, 0)),
                                raw.get(P.channels_of_rpdo(k)[1], (0, 0))) for k in drv._pdos]
        t2 = time.perf_counter()
        gov._slot = None
        t_gov.append(t1 - t0)
        t_both.append(t2 - t0)
        not_armed += cmd.state is not GovernorState.armed
        try:
            drv._write(cmd.governed)
        except Exception as exc:  # noqa: BLE001 - counted, as time_commands does
            FAULTS_DURING_COMMANDS.append(str(exc))
        del frames
        time.sleep(PACE_S)
    return t_gov, t_both, not_armed


def command_costs(n):
    print(f"\n1. Cost per command, {len(CHANNELS)} channels = 3 RPDOs, one command per {PACE_S * 1e3:.0f} ms (p50, p99)")
    channel = f"bench-{uuid.uuid4().hex[:6]}"
    with SimulatedCanopenNode(5, channel=channel):
        drv = CanopenStimulator(parse_spec(f"virtual:node=5:channel={channel}"))
        gov = Governor(load_profile(PROFILE), drv, threads=False, install_exit_handlers=False)
        gov.open()                                   # opens the driver at FREQUENCY_HZ on CHANNELS
        print(" virtual bus (in process)")
        row("driver _write (checks + encode + send)", time_commands(drv, n))
        row("baseline: canopen PdoMap, set 5 variables + transmit x3", time_canopen_pdo(drv, n))
        row("floor: Network.send_message of packed bytes x3", time_bare_send(drv, n))
        t_gov, t_both, not_armed = time_governed(gov, drv, n)
        row("Governor.command (6 channels, no I/O)", t_gov)
        row("Governor.command + driver encode (checks + RPDO bytes)", t_both,
            extra=f"  ({not_armed} commands not armed)" if not_armed else "")
        gov.close()
    if FAULTS_DURING_COMMANDS:
        print(f"  ({len(FAULTS_DURING_COMMANDS)} fault(s) during the run, re-enabled: {FAULTS_DURING_COMMANDS[0][:120]})")
        FAULTS_DURING_COMMANDS.clear()
    with tempfile.TemporaryDirectory() as tmp, NodeProcess(5, Path(tmp)) as proc:
        drv = CanopenStimulator(parse_spec(f"slcan:{proc.port}:node=5:settle_s=0"))
        drv.open(FREQUENCY_HZ, CHANNELS)
        print(" slcan over the simulated adapter's pty (node in another process)")
        row("driver _write (checks + encode + send)", time_commands(drv, n))
        row("baseline: canopen PdoMap, set 5 variables + transmit x3", time_canopen_pdo(drv, n))
        row("floor: Network.send_message of packed bytes x3", time_bare_send(drv, n))
        drv.close()
    if FAULTS_DURING_COMMANDS:
        print(f"  ({len(FAULTS_DURING_COMMANDS)} fault(s) during the run, re-enabled: {FAULTS_DURING_COMMANDS[0][:120]})")


class Follow:
    """The node log, read incrementally; remembers the node time of the last host heartbeat it saw."""

    def __init__(self, path):
        self._f = LogFollower(path)
        self.last_host_hb = None

    def wait(self, pred, timeout_s=2.0, after=None):
        """The first new event matching `pred` (and later than node time `after`), None on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for e in self._f.new():
                if e["ev"] == "host_hb":
                    self.last_host_hb = e["t"]
                if (after is None or e["t"] > after) and pred(e):
                    return e
            time.sleep(0.0005)
        return None


def node_outputs(proc) -> Outputs:
    """The node's output-stage changes from its own log: on = any channel's current above zero."""
    return Outputs(LogFollower(proc.log_path).new,
                   lambda e: (e["t"], any(c > 0 for c in e["currents_ma"])) if e.get("ev") == "output" else None,
                   time_key="t")


def slcan_governor(proc, install_exit_handlers=True):
    return Governor(fault_profile(), CanopenStimulator(parse_spec(f"slcan:{proc.port}:node=5:settle_s=0")),
                    install_exit_handlers=install_exit_handlers)


def fault_to_zero(n, n_slow):
    print(f"\n2. Time from a fault to zero at the simulated node (slcan, node in another process; from the "
          f"injection, the node's own log; N per kind = {n}, slow kinds {n_slow})")
    print(FAULT_HEADER, flush=True)
    device_limit_ms = P.HEARTBEAT_CONSUMER_MS + DEVICE_MARGIN_MS
    quiet_thread_exceptions()
    results = []
    with tempfile.TemporaryDirectory() as tmp, NodeProcess(5, Path(tmp)) as proc:
        outputs = node_outputs(proc)
        gov = slcan_governor(proc)                 # exit hooks installed: the `exception` path needs them
        gov.open()
        drv = gov._driver
        loop = ControlLoop(gov)

        def knob(cmd, **args):
            def inject(i):
                reply = proc.knob(cmd, **args)
                if not reply.get("ok"):
                    raise RuntimeError(f"the simulated node refused knob {cmd} {args}: {reply}")
                return reply["t"]                                   # the node's own time of the injection
            return inject

        def unknob(cmd, **args):
            return lambda: proc.knob(cmd, **args)

        def host_heartbeat_off(i):
            t = time.monotonic()
            drv._producer.heartbeat_enabled = False
            return t

        def host_heartbeat_on():
            drv._producer.heartbeat_enabled = True

        kinds = host_side_kinds(gov, loop, n) + [
            ("stimulator_error (node EMCY, output stage)", HOST_LIMIT_MS, n,
             knob("emcy", fault="output_stage"), None),
            ("stimulator_silent (node silence)", HOST_LIMIT_MS, n, knob("silence", on=True),
             unknob("silence", on=False)),
            ("stimulator_silent (node heartbeat missing)", HOST_LIMIT_MS, n, knob("heartbeat", on=False),
             unknob("heartbeat", on=True)),
            ("stimulator_silent (node bus-off)", HOST_LIMIT_MS, n, knob("bus_off", on=True),
             unknob("bus_off", on=False)),
            ("can_adapter_error (host adapter bus-off)", device_limit_ms, n, knob("adapter_bus_off", on=True),
             unknob("adapter_bus_off", on=False)),
            ("host heartbeat stops (node consumer 100+25)", P.HEARTBEAT_CONSUMER_MS + P.HOST_HEARTBEAT_PERIOD_S * 1e3,
             n, host_heartbeat_off, host_heartbeat_on),
        ]
        # knobs of the simulated node that not every tree has: a reply delay beyond the host's 60 ms node
        # heartbeat timeout, and a burst of spoiled bytes on the adapter's line to the host
        if "delay" in NODE_KNOBS:
            delay_ms = P.NODE_HEARTBEAT_TIMEOUT_S * 1e3 + 40
            kinds.append((f"stimulator_silent (node replies {delay_ms:.0f} ms late)", HOST_LIMIT_MS, n,
                          knob("delay", delay_ms=delay_ms), unknob("delay", on=False)))
        if "corrupt" in NODE_KNOBS:
            kinds.append(("stimulator_corrupt (adapter: 64 bytes spoiled)", HOST_LIMIT_MS, n,
                          knob("corrupt", burst_bytes=64), unknob("corrupt", on=False)))
        for name, limit_ms, count, inject, undo in kinds:
            res = run_kind(FaultResult(name, limit_ms, count), gov, loop, outputs, inject, undo)
            results.append(res)
            print(res.line(), flush=True)
        loop.close()
        gap_ms = drv._producer.max_heartbeat_gap_s * 1e3
        gov.close()
    for run in (lambda: adapter_vanish(n_slow, device_limit_ms), lambda: host_signal(n_slow)):
        res = run()
        results.append(res)
        print(res.line(), flush=True)
    print(f"  (max host heartbeat gap during the in-process kinds: {gap_ms:.1f} ms)")
    return results


def adapter_vanish(n, limit_ms):
    """The host's CAN adapter vanishes (USB pulled): a new node process each time; the node's heartbeat
    consumer zeroes it."""
    res = FaultResult("port_gone (adapter vanishes; node consumer)", limit_ms, n)
    for _ in range(n):
        with tempfile.TemporaryDirectory() as tmp, NodeProcess(5, Path(tmp)) as proc:
            outputs = node_outputs(proc)
            gov = slcan_governor(proc, install_exit_handlers=False)
            try:
                gov.open()
                loop = ControlLoop(gov)
                if not ensure_stimulating(gov, loop, outputs):
                    res.skipped += 1
                else:
                    t_inj = proc.knob("vanish")["t"]
                    dt = outputs.zero_for_good(t_inj, lambda: gov.state is GovernorState.fault,
                                               3 * limit_ms / 1e3 + 1.0)
                    res.add(dt, fault_names(gov))
                loop.close()
            finally:
                gov.close()
    return res


def host_child(spec):
    """A governed host process (exit handlers installed): arms, prints 'armed', commands until a signal."""
    logging.disable(logging.CRITICAL)
    gov = Governor(fault_profile(), CanopenStimulator(parse_spec(spec)))
    gov.open()
    gov.arm("bench: signal child")
    print("armed", flush=True)
    k = 0
    while True:
        gov.command(fault_acts(k), time.monotonic())
        k += 1
        time.sleep(0.011)


def host_signal(n):
    """SIGTERM to a governed host process (this file with --host-child): its handler zeroes, then it exits."""
    res = FaultResult("signal (SIGTERM to the host process)", HOST_LIMIT_MS, n)
    with tempfile.TemporaryDirectory() as tmp, NodeProcess(5, Path(tmp)) as proc:
        outputs = node_outputs(proc)
        for _ in range(n):
            t_start = time.monotonic()
            host = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--host-child",
                                     f"slcan:{proc.port}:node=5:settle_s=0"],
                                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            try:
                if host.stdout.readline().strip() != "armed" or not outputs.on_after(t_start):
                    res.skipped += 1
                    continue
                sigterm_to_zero(host, outputs, res)
            finally:
                reap(host)
    return res


def frame_latency(n):
    """Baseline of section 2: one frame host -> node over the same slcan path, node-logged."""
    with tempfile.TemporaryDirectory() as tmp, NodeProcess(5, Path(tmp)) as proc:
        drv = CanopenStimulator(parse_spec(f"slcan:{proc.port}:node=5:settle_s=0"))
        drv.open(FREQUENCY_HZ, [1])
        follow = Follow(proc.log_path)
        follow.wait(lambda e: False, timeout_s=0.05)
        lat = []
        for i in range(n):
            t0 = time.monotonic()
            drv._write([Setpoint(1, 10.0 + (i % 10), 300)])
            counter = drv._counter
            e = follow.wait(lambda e: e["ev"] == "rx_setpoint" and e["counter"] == counter)
            if e:
                lat.append(e["t"] - t0)
            time.sleep(0.005)
        drv.close()
    row("baseline: one RPDO host -> node (one-way frame latency)", lat, "ms", 1e3)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--host-child"]:
        return host_child(argv[1])
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=200, help="faults of each kind (default 200)")
    parser.add_argument("--n-slow", type=int, default=20,
                        help="injections of the kinds that need a new process: port_gone, signal (default 20)")
    parser.add_argument("--commands", type=int, default=1000, help="commands timed per variant (default 1000)")
    parser.add_argument("--quick", action="store_true",
                        help="a check in about a minute: 200 commands, 5 faults per kind, 2 of the slow kinds")
    args = parser.parse_args(argv)
    if args.quick:
        args.commands, args.n, args.n_slow = 200, 5, 2
    logging.basicConfig(level=logging.CRITICAL)     # the injected faults are logged as errors by design
    logging.disable(logging.CRITICAL)
    print("bench_stim_canopen: canopen", __import__("canopen").__version__, "python-can", __import__("can").__version__)
    command_costs(args.commands)
    fault_to_zero(args.n, args.n_slow)
    frame_latency(args.n)


if __name__ == "__main__":
    main()
