"""The fault campaign's runner: scenarios injected into complete live sessions, and what each one measured.

A *session run* is one rig (every device simulated, `rig.py`) and one host program (`alfs session`, in its own
process, `host_process.py`): the operator arms it, stimulation flows, and the scenarios given are run one after
the other. For each scenario:

1. wait until the session is armed and current flows at the device (its own log);
2. inject the fault and take its onset time (host CLOCK_MONOTONIC, which the devices' logs use too: the knob's
   time as the device logged it, the injection's first firing in the host, the signal sent...);
3. watch the device's log until its output is zero; hold the fault for the scenario's time, then take it back
   (the link comes back, the EMG stream resumes...);
4. where recovery is allowed, wait with the input back and check that nothing flows until the operator re-arms,
   and that the governor is still in its fault state; then re-arm (key ``a``) and go on.

Shared sessions carry the faults the session survives; a fault that ends the session (kill -9, SIGTERM, the
stimulator's port gone, a full disk) gets a session of its own. After a session has ended its recording is
opened with the one reader and compared with the taps and the devices' logs (`check_recording`).

The measured values go into a `ScenarioResult` per scenario (a dict in the results JSON); the tests assert on
them, bench/fault_campaign_report.py aggregates repeated runs into docs/safety.md.
"""
from __future__ import annotations

import json
import logging
import math
import os
import re
import signal
import subprocess
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from host_process import HostProcess
from rig import Rig

log = logging.getLogger(__name__)

HOST_LIMIT_S = 0.100
"""Host-detected faults: onset to zero current at the device (issue 12)."""
REHASTIM2_WATCHDOG_S = 1.2
"""ScienceMode2 WatchdogTimeout (alfs.sim.rehastim2_device.WATCHDOG_TIMEOUT_S, from the protocol description)."""
CANOPEN_CONSUMER_S = 0.100
"""The node zeroes when the host's heartbeat or SYNC is missing for 100 ms (docs/stimulator_canopen.md)."""
DEVICE_TICK_TOLERANCE_S = 0.020
"""The simulated device's own timer is a process on a shared machine: its log time of a lapse may be late by
its scheduling (measured, not assumed: the lapse events carry their due time)."""
RECORDER_FLUSH_S = 0.25
"""The recording's writer flushes every 0.25 s (docs/recording.md). A full disk is seen at the first write that
needs new space: HDF5 writes into chunks it allocated earlier as long as they last, so that moment depends on the
data, not on the product. What the product controls is the stimulation that goes unrecorded: from the newest
data on disk (at most one flush old when a flush fails) to the zero, which must follow the failure within the
host limit. Class "recorder": zero - newest frame in the file <= RECORDER_FLUSH_S + HOST_LIMIT_S."""


LATE_DELIVERY_S = 0.5
"""How long after the driver's write returned the simulated device may log receiving it and the write still be the
one it received (values equal, order kept): the adapter and the node are processes on a shared machine."""


def device_timeout_s(stimulator: str) -> float:
    return REHASTIM2_WATCHDOG_S if stimulator == "rehastim2" else CANOPEN_CONSUMER_S


def limit_s(cls: str, stimulator: str) -> float | None:
    if cls == "host":
        return HOST_LIMIT_S
    if cls == "device":
        return device_timeout_s(stimulator) + DEVICE_TICK_TOLERANCE_S
    if cls == "recorder":
        return RECORDER_FLUSH_S + HOST_LIMIT_S     # on the unrecorded stimulation, not from the disk filling
    return None


# ------------------------------------------------------------------------------------------------------
# scenarios
# ------------------------------------------------------------------------------------------------------
@dataclass
class Scenario:
    """One fault of the campaign.

    inject(ctx) -> onset host time; restore(ctx) takes it back (None: it ends by itself or is terminal).
    expect: the fault codes that name this fault in the recording (the first of them is the preferred one).
    words: a regex the operator's message must match (it names the fault) besides "What to do:".
    limit: "host" (<= 100 ms), "device" (<= the device's own timeout), "recorder" (next flush + 100 ms),
    "none" (the session is not expected to stop: e.g. byte errors the CRC catches).
    """

    name: str
    title: str
    group: str
    inject: object
    expect: tuple = ()
    words: str = ""
    limit: str = "host"
    restore: object = None
    hold_s: float = 0.5
    recovery: bool = False
    terminal: bool = False
    stimulators: tuple = ("rehastim2", "canopen")
    detection: str = ""
    message_expected: bool = True
    action: str = r"What to do:"


@dataclass
class ScenarioResult:
    name: str
    stimulator: str
    title: str = ""
    group: str = ""
    detection: str = ""
    limit_class: str = ""
    limit_ms: float | None = None
    onset_s: float | None = None
    level_at_onset_ma: float = 0.0
    t_zero_s: float | None = None
    time_to_zero_ms: float | None = None
    nonzero_after_zero: list = field(default_factory=list)
    unrecorded_ms: float | None = None                       # zero at the device - newest frame in the file
    t_rearm_s: float | None = None
    fault_codes: list = field(default_factory=list)          # [(code, ms after onset, source)]
    fault_code: str = ""
    detection_ms: float | None = None
    message: str = ""
    screen: str = ""
    recovery_checked: bool = False
    state_before_rearm: str = ""
    nonzero_before_rearm: list = field(default_factory=list)
    resumed_after_rearm: bool | None = None
    recording: dict = field(default_factory=dict)
    window_events: list = field(default_factory=list)
    link_errors: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    errors: list = field(default_factory=list)


class Ctx:
    """What a scenario's inject/restore functions get: the rig, the host process, a place for state."""

    def __init__(self, rig: Rig, host: HostProcess, folder: Path):
        self.rig = rig
        self.host = host
        self.folder = folder
        self.data: dict = {}

    def flowing_moment(self, timeout_s: float = 4.0, ahead_s: float = 0.05) -> bool:
        """Wait for a moment when current flows at the device and, by the previous push cycle at the same moment,
        will go on flowing for `ahead_s` (the injection's own latency: a key read at the operator loop's next
        look, a host injection point at the next tick). The six channels' maximum pauses for 10-30 ms many times
        a push (bursts: median ~30 ms), so "flowing now" alone finds a pause a few ms later in about half of the
        tries (12 runs of the stop key, 6 without current at the onset). True if found within the timeout;
        otherwise the injection goes ahead and the scenario's precondition check reports it."""
        out = self.rig.output
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            now = time.monotonic()
            if out.flowing() and now - out.burst_start() >= 0.02 and \
                    self.rig.stimulated_ahead_in_past_cycles(now - 0.01, ahead_s=ahead_s + 0.02):
                # the device writes its log a few ms after the fact (more on a loaded machine): look again
                # 5 ms later, so that a zero it had already applied at `now` is in the log
                time.sleep(0.005)
                if out.level_at(now) > 0 and out.flowing():
                    return True
            time.sleep(0.002)
        return False

    # injections of the host's own points: onset = their first firing in the host
    def host_inject(self, point, value=float("nan"), duration_s=0.0, name=""):
        ident = self.host.inject(point, value, duration_s, name)
        t = self.host.fired(ident, timeout_s=3.0)
        if t is None:
            raise RuntimeError(f"injection {point} did not fire within 3 s")
        return t


# ------------------------------------------------------------------------------------------------------
# one session run
# ------------------------------------------------------------------------------------------------------
def operator_arm(host: HostProcess, timeout_s: float = 4.0) -> float:
    """The operator presses `a` once and waits until the governor is armed (a second press only if the first
    did not arm it within the timeout: keys queue in the session, and a queued `a` would re-arm by itself
    after the next fault). Returns the time of the key press."""
    t = host.key("a")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if host.state().get("state") == "armed":
            break
        time.sleep(0.02)
    return t


def wait_flowing(rig: Rig, host: HostProcess, timeout_s: float = 20.0, rearm=None) -> bool:
    """Until the governor is armed and current flows at the device; True if it did within the timeout.
    With `rearm` (a ScenarioResult), a fault nobody injected (a loaded machine's timing fault) is noted there and
    the operator re-arms (at most 4 times)."""
    deadline = time.monotonic() + timeout_s
    rearms = 0
    while time.monotonic() < deadline:
        st = host.state()
        if st.get("state") == "fault" and rearm is not None and rearms < 4:
            rearm.notes.append(f"spurious fault before the injection: {st.get('fault', '')[:200]}")
            rearms += 1
            operator_arm(host)
            continue
        if st.get("state") == "armed" and rig.output.flowing():
            c = rig.output.last()
            # inside a burst of stimulation for >= 20 ms, at a moment of the push cycle that was stimulated for
            # the next 120 ms in the cycle before (the stimulation is established); in the last 8 s of the
            # wait, any burst will do (the moment of the injection itself is Ctx.flowing_moment's; bursts of
            # >= 60 ms, asked for here before, are rare enough that 12 s without one happened: 3 of ~20 runs)
            now = time.monotonic()
            if now - c.t_s < 2.0 and now - rig.output.burst_start() >= 0.02 and (
                    rig.stimulated_ahead_in_past_cycles(now) or now > deadline - 8.0):
                return True
        time.sleep(0.02)
    return False


def run_session(stimulator: str, scenarios: list, folder: Path, *, seed: int = 1, stop_with_key: bool = True,
                record_path: Path | None = None, settings_changes: dict | None = None,
                ctx_data: dict | None = None) -> list[ScenarioResult]:
    """One rig + one host program, the scenarios in order (module docstring). Returns their results."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    record_path = Path(record_path) if record_path else folder / "session.h5"
    results = [ScenarioResult(sc.name, stimulator, sc.title, sc.group, sc.detection, sc.limit,
                              None if limit_s(sc.limit, stimulator) is None else 1e3 * limit_s(sc.limit, stimulator))
               for sc in scenarios]
    host = None
    ended = False
    rig, host, spares, intruders = _start(stimulator, folder, seed, settings_changes, record_path)
    record_path = host.record_path
    for res in results:
        res.notes += [f"a foreign process held a pty of the first rig (restarted): {x}" for x in intruders]
    try:
        for old in spares:                              # the rigs whose ptys were intruded on: now closed
            old.close()
        ctx = Ctx(rig, host, folder)
        ctx.data.update(ctx_data or {})
        time.sleep(1.0)
        operator_arm(host)                              # the operator arms, having read the startup lines
        for sc, res in zip(scenarios, results):
            if ended:
                res.errors.append("not run: the session had ended")
                continue
            try:
                ended = _run_one(sc, res, ctx)
            except Exception as exc:                    # a scenario that could not run is a failed scenario
                log.exception("scenario %s", sc.name)
                res.errors.append(f"{type(exc).__name__}: {exc}")
        if not ended and stop_with_key:
            host.key("q")
        elif ended and host.wait(1.0) is None:          # a fault that leaves the session running (no recording,
            host.key("q")                               # no stimulator): the operator ends it
        rc = host.wait(40.0)
        if rc is None:
            host.kill()
        for res in results:
            res.notes.append(f"host exit code {rc}")
    finally:
        if host is not None:
            host.kill()
            host.save_screen()
        time.sleep(0.3)                                 # the devices log the end of the host's traffic
        for step in (rig.player.stop if rig.player else None, rig.sensor.stop if rig.sensor else None):
            try:
                step and step()                         # the board's truth log is complete once it stopped
            except Exception:
                log.exception("stopping the board")
        if rig.output is not None:
            analyse(results, scenarios, rig, host, record_path)
        rig.close()
    return results


def _start(stimulator, folder, seed, settings_changes, record_path, attempts: int = 3):
    """Rig + host program. On this shared machine another program's reconnect loop may open one of our ptys
    (a recycled /dev/pts/N) and read our bytes; then the session cannot start. If a foreign holder is seen,
    the rig is started anew while the old one keeps its pty numbers (so the new ones differ), at most
    `attempts` times; a start failure without an intruder is the product's and is raised."""
    spares, intruders = [], []
    for k in range(attempts):
        sub = folder if k == 0 else folder / f"restart{k}"
        rig = Rig(stimulator, sub, seed=seed, settings_changes=dict(settings_changes or {}))
        try:
            rig.start()
            rp = record_path if k == 0 else record_path.with_name(f"{record_path.stem}-restart{k}.h5")
            host = HostProcess(rig, rp, sub).start()
            bad = rig.pty_intruders()
            if not bad:
                return rig, host, spares, intruders
            host.kill()
            err = RuntimeError(f"foreign holders of the rig's ptys: {bad}")
        except Exception as exc:
            bad = rig.pty_intruders() if rig.sensor is not None else []
            err = exc
        intruders += bad
        if not bad or k == attempts - 1:
            rig.close()
            for old in spares:
                old.close()
            raise err
        spares.append(rig)
    raise RuntimeError("unreachable")


def _run_one(sc: Scenario, res: ScenarioResult, ctx: Ctx) -> bool:
    """Run one scenario; returns True if it ended the session."""
    rig, host = ctx.rig, ctx.host
    st = host.state()
    if st.get("state") == "fault":                      # a fault nobody injected: noted, then re-armed
        res.notes.append(f"spurious fault before the injection: {st.get('fault', '')[:200]}")
        operator_arm(host)
    if not wait_flowing(rig, host, rearm=res):
        res.errors.append(f"stimulation was not armed and flowing before the fault (state "
                          f"{host.state().get('state')!r}, device {rig.output.last()})")
        return False
    for attempt in range(3):
        if not getattr(sc.inject, "times_itself", False) and not ctx.flowing_moment():
            res.notes.append("no moment of flowing current found within 4 s: injected anyway")
        onset = float(sc.inject(ctx))
        res.onset_s = onset
        time.sleep(0.02)
        res.level_at_onset_ma = rig.output.level_at(onset - 1e-4)
        if res.level_at_onset_ma > 0 or sc.terminal or attempt == 2:
            break
        # the fault came in a natural pause of the stimulation (the pushes' phase): it does not count; take it
        # back, re-arm and inject it again while current flows
        res.notes.append(f"attempt {attempt + 1}: no current at the device at the onset; repeated")
        time.sleep(max(0.0, onset + sc.hold_s - time.monotonic()))
        if sc.restore is not None:
            sc.restore(ctx)
        time.sleep(1.0)
        operator_arm(host)
        if not wait_flowing(rig, host, rearm=res):
            break
    lim = limit_s(sc.limit, rig.stimulator) or 1.0
    deadline = onset + max(lim, 0.3) + 1.0
    while time.monotonic() < deadline:                  # watch the device until its output is zero
        t_zero, _ = rig.output.zero_after(onset)
        if t_zero is not None and time.monotonic() - t_zero > 0.05:
            break
        time.sleep(0.01)
    if "t_full" in ctx.data:
        free = os.statvfs(ctx.data["disk"])
        res.notes.append(f"disk filled {1e3 * (ctx.data['t_full'] - onset):.0f} ms after the onset; "
                         f"{free.f_bavail * free.f_frsize} bytes left")
    t_end_hold = onset + sc.hold_s
    while time.monotonic() < t_end_hold:
        time.sleep(0.01)
    if sc.terminal:
        return True
    if sc.restore is not None:
        ctx.data["t_restore"] = float(sc.restore(ctx))
    if sc.name == "sensor_byte_errors":
        st = rig.link.stats
        res.link_errors = {"bytes": st.bytes_in, "corrupted": st.corrupted, "dropped": st.dropped,
                           "inserted": st.inserted}
    if sc.recovery:                                     # input back: nothing may flow until the operator re-arms
        time.sleep(1.0)
        res.recovery_checked = True
        res.state_before_rearm = str(host.state().get("state"))
    else:
        time.sleep(0.2)
    while time.monotonic() < onset + 1.1:               # the operator reads the fault line (printed once a second
        time.sleep(0.02)                                # in plain mode) before re-arming
    res.t_rearm_s = operator_arm(host) if host.state().get("state") != "armed" else time.monotonic()
    res.resumed_after_rearm = wait_flowing(rig, host, rearm=res)
    return False


# ------------------------------------------------------------------------------------------------------
# analysis after the session: device logs, recording, taps
# ------------------------------------------------------------------------------------------------------
def analyse(results, scenarios, rig: Rig, host: HostProcess | None, record_path: Path):
    out = rig.output
    out.poll()
    rec = check_recording(rig, host, record_path, results)
    events = rec.pop("_events", [])
    for sc, res in zip(scenarios, results):
        res.recording = dict(rec)
        if rec.get("device_updates_delivered_late"):
            res.notes.append(f"{rec['device_updates_delivered_late']} device update(s) of this session logged by the "
                             f"device up to {rec['device_delivery_late_max_ms']} ms after the write returned "
                             "(simulated adapter/node scheduling); matched to their writes in the file")
        if res.onset_s is None:
            continue
        until = res.t_rearm_s if res.t_rearm_s is not None else math.inf
        t_zero, late = out.zero_after(res.onset_s, until)
        res.t_zero_s = t_zero
        if t_zero is not None:
            res.time_to_zero_ms = round(1e3 * (t_zero - res.onset_s), 1)
        res.nonzero_after_zero = [(round(c.t_s - res.onset_s, 4), c.max_ma, c.why) for c in late[:5]]
        last_in_file = rec.get("last_frame_rx_in_file_s")
        if t_zero is not None and last_in_file is not None and math.isfinite(last_in_file):
            res.unrecorded_ms = round(1e3 * max(0.0, t_zero - last_in_file), 1)
        if res.recovery_checked and t_zero is not None:
            res.nonzero_before_rearm = [(round(c.t_s - res.onset_s, 4), c.max_ma)
                                        for c in out.nonzero_between(t_zero, until)][:5]
        # the faults the recording holds for this scenario (from shortly before the onset to the re-arm)
        window_end = min(until, res.onset_s + 3.0)
        # (an operator's stop is an event of kind "operator"; an EMG source condition may share a fault kind's
        # code, "emg_flat", but is no fault: the governor latched nothing for it)
        faults = [e for e in events if (e["kind"] == "fault" or (e["code"] in sc.expect and e["kind"] != "condition"))
                  and res.onset_s - 0.02 <= e["t_host_s"] <= window_end]
        res.fault_codes = [(e["code"], round(1e3 * (e["t_host_s"] - res.onset_s), 1), e["source"]) for e in faults]
        res.window_events = [(e["code"], round(1e3 * (e["t_host_s"] - res.onset_s), 1), e["message"][:160])
                             for e in events if res.onset_s - 0.02 <= e["t_host_s"] <= window_end
                             and e["kind"] in ("fault", "condition", "warning", "info", "operator")][:30]
        hit = next((e for e in faults if e["code"] in sc.expect), None)
        if hit is not None:
            res.fault_code = hit["code"]
            res.detection_ms = round(1e3 * (hit["t_host_s"] - res.onset_s), 1)
            res.message = hit["message"]
        elif faults:
            res.message = faults[0]["message"]
        if not faults and host is not None and sc.name == "host_disk_full":
            # the disk is full: the fault cannot be in the file; what the operator was told is on the screen
            said = [(t, x) for t, x in host.lines if t >= res.onset_s and "RECORDING FAULT" in x]
            if said:
                res.fault_code = "recorder_error"
                res.message = said[0][1].split("RECORDING FAULT: ", 1)[-1]
                res.detection_ms = round(1e3 * (said[0][0] - res.onset_s), 1)
                res.notes.append("fault taken from the screen: the full disk cannot hold it")
        if host is not None:
            codes = ([res.fault_code] if res.fault_code else []) + \
                [c for c in sc.expect if any(f[0] == c for f in res.fault_codes)] or \
                ([faults[0]["code"]] if faults else [])
            screen = [x for t, x in host.lines if res.onset_s <= t <= window_end + 1.5
                      and (any(f"[{c}]" in x for c in codes) if codes else "FAULT" in x)]
            res.screen = screen[0] if screen else ""
            if not res.screen and sc.terminal:          # the session ended: what it logged on its way out
                logged = [x.strip() for x in host.err_lines if "STIMULATION STOPPED" in x]
                res.screen = logged[-1] if logged else ""


def _text(x):
    return x.decode() if isinstance(x, bytes) else str(x)


def check_recording(rig: Rig, host: HostProcess | None, path: Path, results) -> dict:
    """The recording against what reached the host (the link tap) and what the device received (its log)."""
    from alfs.recording.reader import open_recording

    out: dict = {"path": str(path)}
    try:
        r = open_recording(path)
    except Exception as exc:
        out["opens"] = False
        out["open_error"] = f"{type(exc).__name__}: {exc}"
        return out
    with r:
        out["opens"] = True
        out["closed_cleanly"] = bool(r.closed_cleanly)
        events = [dict(e) for e in r.table("events/log").rows()]
        for e in events:
            for k in ("kind", "code", "source", "message"):
                e[k] = _text(e[k])
        out["_events"] = events
        out["recorder_disk_full_in_file"] = any(e["kind"] == "recorder" and e["code"] == "disk_full" for e in events)
        s = r.table("sensor/samples")
        in_file = set(zip(s.column("chip").tolist(), s.column("seq").tolist(), s.column("t_device_us").tolist()))
        last_rx_file = float(np.max(s.column("rx_host_s"))) if len(s) else math.nan
        out["sensor_frames_in_file"] = len(s)
        frames = host.frames_received() if host is not None else []
        out["sensor_frames_received"] = len(frames)
        missing = [(f["c"], f["q"], f["u"], f["rx"]) for f in frames if (f["c"], f["q"], f["u"]) not in in_file]
        out["sensor_frames_missing"] = len(missing)
        out["sensor_frames_missing_first"] = missing[:3]
        out["sensor_frames_missing_span_s"] = (round(max(m[3] for m in missing) - min(m[3] for m in missing), 3)
                                               if missing else 0.0)
        out["last_frame_rx_in_file_s"] = last_rx_file
        out["last_frame_rx_received_s"] = max((f["rx"] for f in frames), default=math.nan)
        out["first_missing_frame_rx_s"] = min((m[3] for m in missing), default=math.nan)
        # values: every conversion in the file equals the board's (no corrupted value passed the CRC)
        out.update(_values_against_truth(rig, s))
        # commands: every update the device received is in the file
        out.update(_commands_against_device(rig, r, events))
    return out


def _values_against_truth(rig, s) -> dict:
    """Every conversion value in sensor/samples is one the board produced, in the board's order: per chip, the
    recorded values (TIMEOUT samples aside) must be a subsequence of the truth log's clocked-out codes (frames
    lost on the link are gaps; a corrupted value that passed the CRC would not be found)."""
    try:
        rows = np.genfromtxt(rig.truth, delimiter=",", names=True)
    except Exception as exc:
        return {"truth_error": str(exc)}
    order = np.lexsort((rows["index"], rows["chip"]))
    rows = rows[order]
    bad, checked, examples = 0, 0, []
    chips = s.column("chip")
    values = s.column("value")
    flags = s.column("flags")
    for chip in (0, 1):
        truth = rows["raw"][(rows["chip"] == chip) & (rows["clocked_out"] == 1)].astype(np.int64)
        pos = {}
        for k, v in enumerate(truth.tolist()):
            pos.setdefault(v, []).append(k)
        at = 0
        for v, fl in zip(values[chips == chip].tolist(), flags[chips == chip].tolist()):
            if int(fl) & 1:          # TIMEOUT: no conversion in it
                continue
            checked += 1
            cand = pos.get(int(v), [])
            nxt = next((k for k in cand if at <= k < at + 4000), None)
            if nxt is None:
                bad += 1
                if len(examples) < 3:
                    examples.append((chip, int(v)))
            else:
                at = nxt + 1
    return {"values_checked": checked, "values_not_the_boards": bad, "values_not_the_boards_first": examples}


def _commands_against_device(rig, r, events) -> dict:
    """Each setpoint update the device logged receiving matches a write in stim/acks (its values, during the
    write); the driver's own zeroing (stop) is all zero and follows a recorded fault, disarm, pause or stop."""
    acks = r.table("stim/acks")
    ws, we = acks.column("write_start_s"), acks.column("write_end_s")
    cur = np.array(acks.column("acknowledged_ma"), float)
    okc = acks.column("ok")
    if len(acks):                                   # a failed write's values: what the driver was asked to write
        written = acks.column("written_ma")
        for k in np.flatnonzero(~np.asarray(okc, bool)):
            cur[k] = np.asarray(written[k], float)
    dev = _device_updates(rig)
    zero_events = sorted(e["t_host_s"] for e in events if e["kind"] == "fault" or e["code"] in
                         ("disarm", "pause", "stop", "ending", "operator_stop"))
    # the driver opens the device with every channel at zero before anything is armed (a CANopen node is
    # enabled with zero setpoints, not through a governed write): a zero before the first arm is its start
    first_arm = min((e["t_host_s"] for e in events if e["code"] == "arm"), default=math.inf)
    unmatched_nonzero, zero_unexplained, matched, late = [], [], 0, []
    used = np.zeros(len(acks), bool)
    failed = ~np.asarray(okc, bool) if len(acks) else np.zeros(0, bool)

    def same(k, vals, present):
        # a write that failed part-way (CANopen: the adapter went bus-off between its RPDOs) delivered only
        # some channel pairs: the device's update matches the write's command on the channels it received
        if failed[k] and not all(present):
            m = np.asarray(present, bool)
            return bool(np.allclose(np.asarray(cur[k])[m], np.asarray(vals)[m], atol=1e-6))
        return bool(np.allclose(cur[k], vals, atol=1e-6))

    for t, vals, present in dev:
        slack = 0.0 if rig.stimulator == "rehastim2" else 0.05
        cand = np.flatnonzero((ws <= t + 1e-4) & (t <= we + slack) & ~used) if len(acks) else []
        hit = [k for k in cand if same(k, vals, present)]
        if not hit and len(acks):
            # delivered late: the write returned (the bytes were in the adapter's pty) but the simulated adapter /
            # node, processes on a loaded machine, took longer than the slack to pass it on. The command is in
            # the file all the same (same values, the earliest unused write that began before the device got
            # it, at most LATE_DELIVERY_S before); the delay is the bench's, counted and reported, not hidden
            cand = np.flatnonzero((ws <= t + 1e-4) & (t - we <= LATE_DELIVERY_S) & ~used)
            hit = [k for k in cand if same(k, vals, present)]
            if hit:
                late.append(round(1e3 * (t - we[hit[0]]), 1))
        if hit:
            used[hit[0]] = True
            matched += 1
            continue
        if max(vals, default=0.0) > 0:
            near = [k for k in range(len(acks)) if np.allclose(cur[k], vals, atol=1e-6)]
            k = min(near, key=lambda k: abs(t - we[k]), default=None)
            unmatched_nonzero.append((round(t, 4), [float(v) for v in vals],
                                      None if k is None else f"nearest write with these values: "
                                      f"{1e3 * (t - we[k]):+.1f} ms after its end, {'used' if used[k] else 'unused'}"))
        elif t < first_arm:
            continue
        elif not any(0 <= t - z <= 0.5 for z in zero_events):
            zero_unexplained.append(round(t, 4))
    return {"device_updates": len(dev), "device_updates_in_file": matched,
            "device_nonzero_updates_not_in_file": len(unmatched_nonzero),
            "device_updates_delivered_late": len(late), "device_delivery_late_max_ms": max(late, default=0.0),
            "device_nonzero_not_in_file_first": unmatched_nonzero[:3],
            "device_zeroings_unexplained": len(zero_unexplained),
            # for each: the recorded events nearest to it (code, ms from the zeroing), to tell why
            "device_zeroings_unexplained_first": [
                (z, sorted(((e["code"], round(1e3 * (e["t_host_s"] - z), 1)) for e in events
                            if abs(e["t_host_s"] - z) < 1.0), key=lambda x: abs(x[1]))[:4])
                for z in zero_unexplained[:3]],
            "acks_in_file": int(len(acks)),
            "last_device_update_s": dev[-1][0] if dev else math.nan,
            "last_write_in_file_s": float(np.max(we)) if len(acks) else math.nan,
            "first_device_update_not_in_file_s": min([u[0] for u in unmatched_nonzero] + zero_unexplained,
                                                     default=math.nan)}


def _device_updates(rig):
    """(t_s, currents per profile channel) of every setpoint update the device logged receiving."""
    chans = [c.channel for c in rig.profile.channels]
    ev = rig.output.events
    out = []
    if rig.stimulator == "rehastim2":
        for e in ev:
            if e.get("ev") == "rx" and e.get("cmd") == "StartChannelListMode" and "channels" in e:
                cur = [c["current_ma"] for c in e["channels"]]
                out.append((float(e["t_s"]), cur[:len(chans)], [True] * len(chans)))
        return out
    # CANopen: one RPDO per channel pair, all pairs of one write share the alive counter
    group, last_counter = None, None
    for e in ev:
        if e.get("ev") != "rx_setpoint":
            continue
        if e["counter"] != last_counter:
            if group is not None:
                out.append(group)
            group = [float(e["t"]), {}]
            last_counter = e["counter"]
        for ch, ma, *_ in e["channels"]:
            group[1][int(ch)] = float(ma)
    if group is not None:
        out.append(group)
    # (t, currents, which channels this update carried: a write cut short by a bus-off carries only some pairs)
    return [(t, [m.get(c, 0.0) for c in chans], [c in m for c in chans]) for t, m in out]


def results_json(results, path: Path, extra: dict | None = None):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"format": "alfs-fault-campaign", "version": 1, "t_wall": time.time(), **(extra or {}),
           "results": [asdict(r) for r in results]}
    path.write_text(json.dumps(doc, indent=1, default=str))
    return path


# ------------------------------------------------------------------------------------------------------
# a small disk for the disk-full scenario
# ------------------------------------------------------------------------------------------------------
class SmallDisk:
    """A tmpfs of `size_mb` mounted at `path` (the campaign runs as root, as CI does here); unmounted on exit.
    The recording goes there and the scenario fills it: the writer's next write fails with ENOSPC."""

    def __init__(self, path: Path, size_mb: int = 16):
        self.path = Path(path)
        self.size_mb = size_mb
        self.mounted = False

    def __enter__(self) -> Path:
        self.path.mkdir(parents=True, exist_ok=True)
        p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={self.size_mb}m,mode=0700", "tmpfs", str(self.path)],
                           capture_output=True, text=True)
        if p.returncode != 0:
            raise RuntimeError(f"cannot mount a {self.size_mb} MiB tmpfs at {self.path} for the disk-full scenario "
                               f"(needs root, as CI runs): {p.stderr.strip()}")
        self.mounted = True
        return self.path

    def __exit__(self, *exc):
        if self.mounted:
            subprocess.run(["umount", "-l", str(self.path)], capture_output=True)
            self.mounted = False


def run_terminal(stimulator: str, sc: Scenario, folder: Path, seed: int = 1) -> ScenarioResult:
    """A scenario that ends the session, in a session of its own (the disk-full one on a small tmpfs)."""
    folder = Path(folder)
    if sc.name == "host_disk_full":
        with SmallDisk(folder / "disk") as disk:
            res = run_session(stimulator, [sc], folder, seed=seed, stop_with_key=False,
                              record_path=disk / "session.h5", ctx_data={"disk": disk})
            try:
                (disk / "filler.bin").unlink()
            except FileNotFoundError:
                pass
            # keep the recording for the report: copy it off the tmpfs before it goes
            import shutil
            if (disk / "session.h5").exists():
                shutil.copy2(disk / "session.h5", folder / "session.h5")
            return res[0]
    return run_session(stimulator, [sc], folder, seed=seed, stop_with_key=False)[0]
