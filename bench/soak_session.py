"""Soak: a long live session on the simulated bench with periodic Bluetooth drops; latency and memory drift.

    LSLAPICFG=hil_tests/lsl_loopback.cfg .venv/bin/python bench/soak_session.py [--duration-s 600]
        [--drop-every-s 60] [--drop-s 0.8] [--stimulator rehastim2|canopen] [--out DIR]

The complete session of the fault campaign (hil_tests/fault_campaign: the product firmware on the simulated Uno
driven by the reference cycle, the simulated EMG amplifier over LSL, the simulated stimulator; `alfs session`
in its own process), armed for the whole run; every `--drop-every-s` the board's link drops for `--drop-s`
(the session faults, the operator re-arms 1 s after the link is back). The session runs in real time: its
staleness limits and watchdog are host-clock times, so the bench cannot be sped up without changing what it
measures (the simulated board alone runs 6-15x faster, docs/simulator.md).

Reported (a benchmark, not a test: figures side by side, no pass/fail):
- latency from a sensor frame's arrival at the host (rx_host_s) to the governed command of its tick
  (stim/commands t_host_s) and to the device's receipt of that update (the simulated device's own log), p50 /
  p99 / max, per minute of the run: the drift is last minute vs first minute;
- resident memory (VmRSS) of the session process and of the recording's writer process at start and end,
  growth in MiB and MiB per hour;
- what was lost: frames the link handed over that are not in the recording, device updates not in the file.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "hil_tests" / "fault_campaign"))


def rss_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


def children(pid: int) -> list[int]:
    try:
        return [int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def pct(x, q):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if len(x) else math.nan


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=600.0)
    ap.add_argument("--drop-every-s", type=float, default=60.0)
    ap.add_argument("--drop-s", type=float, default=0.8)
    ap.add_argument("--stimulator", default="rehastim2", choices=("rehastim2", "canopen"))
    ap.add_argument("--out", default=str(REPO / "out" / "soak"))
    args = ap.parse_args(argv)
    os.environ.setdefault("LSLAPICFG", str(REPO / "hil_tests" / "lsl_loopback.cfg"))
    os.environ["LSLAPICFG"] = os.path.abspath(os.environ["LSLAPICFG"])   # the session child runs elsewhere

    from campaign import operator_arm, wait_flowing
    from host_process import HostProcess
    from rig import Rig

    out = Path(args.out).resolve()
    if (out / "session.h5").exists():        # the session never overwrites a recording: it would refuse to start
        sys.exit(f"soak: {out / 'session.h5'} exists (an earlier soak's recording): move it away or give --out DIR")
    out.mkdir(parents=True, exist_ok=True)
    rig = Rig(args.stimulator, out, duration_s=args.duration_s + 30.0).start()
    host = HostProcess(rig, out / "session.h5", out).start()
    mem = []
    drops = []
    unplanned = []
    try:
        time.sleep(1.0)
        operator_arm(host)
        wait_flowing(rig, host)
        t0 = time.monotonic()
        pid = host.proc.pid
        writer = children(pid)

        def sample():
            mem.append((time.monotonic() - t0, rss_mib(pid), sum(rss_mib(c) for c in children(pid))))
        sample()
        next_drop = t0 + args.drop_every_s
        next_mem = t0 + 10.0
        next_state = t0
        fault_seen = None
        while time.monotonic() - t0 < args.duration_s:
            now = time.monotonic()
            if now >= next_state:                 # any other fault: noted (not planned), re-armed after 1 s
                next_state = now + 0.25
                st = host.state()
                if st.get("state") == "fault":
                    if fault_seen is None:
                        fault_seen = now
                        unplanned.append((now - t0, st.get("fault", "")[:160]))
                    elif now - fault_seen > 1.0:
                        operator_arm(host)
                        fault_seen = None
                else:
                    fault_seen = None
            if now >= next_drop:
                t = time.monotonic()
                rig.sensor.set_link(False)
                time.sleep(args.drop_s)
                rig.sensor.set_link(True)
                drops.append(t)
                time.sleep(1.0)
                operator_arm(host)                # the operator re-arms once the trace is live again
                wait_flowing(rig, host, timeout_s=15.0)
                next_drop += args.drop_every_s
                next_state = time.monotonic() + 0.5
                fault_seen = None
            if now >= next_mem:
                sample()
                next_mem += 10.0
            time.sleep(0.05)
        sample()
        host.key("q")
        host.wait(60.0)
    finally:
        host.kill()
        time.sleep(0.3)
        rig.player.stop()
        rig.sensor.stop()
        rig.output.poll()
    report(rig, host, out, mem, drops, t0, args, unplanned)
    rig.close()


def report(rig, host, out, mem, drops, t0, args, unplanned):
    from alfs.recording.reader import open_recording
    from campaign import check_recording

    rec = check_recording(rig, host, out / "session.h5", [])
    rec.pop("_events", None)
    with open_recording(out / "session.h5") as r:
        ticks = r.table("pipeline/ticks")
        cmds = r.table("stim/commands")
        acks = r.table("stim/acks")
        t_rx = dict(zip(ticks.column("tick_index").tolist(), ticks.column("rx_host_s").tolist()))
        cmd_tick = cmds.column("tick_index")
        cmd_t = cmds.column("t_host_s")
        state = [x.decode() if isinstance(x, bytes) else str(x) for x in cmds.column("state")]
        armed_share = sum(1 for x in state if x == "armed") / max(1, len(state))
        lat_cmd = [(t - t0, t - t_rx[k]) for k, t, s in zip(cmd_tick.tolist(), cmd_t.tolist(), state)
                   if k in t_rx and s == "armed"]
        # device receipt: each ok write's tick -> the device's rx of it (the write window holds it)
        from campaign import LATE_DELIVERY_S, _device_updates
        dev = _device_updates(rig)
        dev_t = np.array([u[0] for u in dev])           # (t, currents, channels present)
        lat_dev = []
        for k, ws, we, ok in zip(acks.column("tick_index").tolist(), acks.column("write_start_s").tolist(),
                                 acks.column("write_end_s").tolist(), acks.column("ok").tolist()):
            if not ok or k not in t_rx or not len(dev_t):
                continue
            j = int(np.searchsorted(dev_t, ws))
            # CANopen: the adapter and node processes may pass a write on late (campaign.LATE_DELIVERY_S): kept,
            # so that a slow delivery shows in the percentiles instead of dropping out of them
            if j < len(dev_t) and dev_t[j] <= we + (LATE_DELIVERY_S if rig.stimulator == "canopen" else 0.0):
                lat_dev.append((dev_t[j] - t0, dev_t[j] - t_rx[k]))
    minutes = int(math.ceil(args.duration_s / 60.0))
    load = open("/proc/loadavg").read().split()[:3]
    lines = [f"machine: {os.cpu_count()} cores, shared; load average at the end {' '.join(load)} (1/5/15 min)",
             f"soak: {args.duration_s:.0f} s live session ({rig.stimulator}), link drop of {args.drop_s:g} s every "
             f"{args.drop_every_s:g} s ({len(drops)} drops), real time (host-clock limits)",
             "latency (ms)            minute   n      p50     p99     max"]
    per_min = {}
    for name, lat in (("frame -> command", lat_cmd), ("frame -> device rx", lat_dev)):
        for m in range(minutes):
            x = [1e3 * v for t, v in lat if m * 60 <= t < (m + 1) * 60]
            if not x:
                continue
            per_min.setdefault(name, []).append((m, len(x), pct(x, 50), pct(x, 99), float(np.max(x))))
            if m in (0, minutes - 1) or minutes <= 3:
                lines.append(f"  {name:22s} {m + 1:4d} {len(x):6d} {pct(x, 50):7.2f} {pct(x, 99):7.2f} {np.max(x):7.2f}")
        allx = [1e3 * v for _, v in lat]
        lines.append(f"  {name:22s}  all {len(allx):6d} {pct(allx, 50):7.2f} {pct(allx, 99):7.2f} "
                     f"{(max(allx) if allx else math.nan):7.2f}")
        pm = per_min.get(name, [])
        if len(pm) >= 2:
            lines.append(f"  {name:22s} drift (last minute - first): p50 {pm[-1][2] - pm[0][2]:+.2f} ms, "
                         f"p99 {pm[-1][3] - pm[0][3]:+.2f} ms")
    m0, m1 = mem[0], mem[-1]
    mh = min(mem, key=lambda m: abs(m[0] - (m0[0] + m1[0]) / 2))
    hours = max(1e-9, (m1[0] - m0[0]) / 3600.0)
    lines += ["memory (VmRSS, MiB)     start      end   growth   per hour",
              f"  session process     {m0[1]:8.1f} {m1[1]:8.1f} {m1[1] - m0[1]:+8.1f} {(m1[1] - m0[1]) / hours:+9.1f}",
              f"  recording writer    {m0[2]:8.1f} {m1[2]:8.1f} {m1[2] - m0[2]:+8.1f} {(m1[2] - m0[2]) / hours:+9.1f}",
              f"  growth first half / second half: session {mh[1] - m0[1]:+.1f} / {m1[1] - mh[1]:+.1f} MiB, writer "
              f"{mh[2] - m0[2]:+.1f} / {m1[2] - mh[2]:+.1f} MiB (a leak grows alike in both; a cache filling up slows)",
              f"recording: {rec.get('sensor_frames_in_file')} sensor frames in the file of {rec.get('sensor_frames_received')} "
              f"the link handed over ({rec.get('sensor_frames_missing')} missing); {rec.get('device_updates_in_file')} of "
              f"{rec.get('device_updates')} device updates matched to writes in the file "
              f"({rec.get('device_nonzero_updates_not_in_file')} non-zero not in it); closed cleanly: "
              f"{rec.get('closed_cleanly')}",
              f"stimulation armed for {100 * armed_share:.0f} % of the commands; faults not caused by a planned drop: "
              f"{len(unplanned)}" + "".join(f"\n  at {t:6.1f} s: {m}" for t, m in unplanned[:12])]
    text = "\n".join(lines)
    print(text)
    (out / "soak_report.txt").write_text(text + "\n")
    (out / "soak.json").write_text(json.dumps({"memory": mem, "per_minute": per_min, "recording": rec,
                                               "drops": [d - t0 for d in drops],
                                               "unplanned_faults": unplanned}, default=str, indent=1))


if __name__ == "__main__":
    main()
