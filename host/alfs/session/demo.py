"""`alfs demo`: the live session with every device simulated, then the report and the accounting.

- The person: the default reference cycle's pushrim forces, played by `CycleSchedule` at the cycle's period
  with a 3 % cycle-to-cycle spread (seeded), after 2.5 s of rest (the identity check and the re-tare need
  an unloaded pushrim).
- The ALFS: the product firmware on the simulated Uno (alfs.sim.sensor), paced to real time, driven by those
  forces through its modelled load cells; the session reads it through its pty like /dev/rfcomm0, with the
  simulated board's calibration record.
- The EMG: the simulated amplifier (alfs.sim.emg_amplifier), 6 channels at 2 kHz over LSL (machine-scope
  config, hil_tests/lsl_loopback.cfg), whose envelopes follow a voluntary activation = `voluntary_fraction`
  x the controller's required activation (the tables') at the same moment of the same cycle schedule; its
  per-channel amplitude is set so that full activation gives the profile's MVC level.
- The stimulator: the simulated RehaStim2 (alfs.sim.rehastim2: its own process on a pty, the device side of
  ScienceMode2, logging every packet it receives with its time), driven through the real RehaStim2 driver
  (pysciencemode) behind the governor; or, with ``stimulator="sim"``, the in-process simulated stimulator.

The session auto-arms after a visible countdown (a demo: nobody is stimulated). At the end the simulated
board is frozen and the amplifier stopped, the session drains what is in flight and stops (zero first),
then the accounting compares the recording with what the simulators produced: every sensor conversion,
every EMG sample, every governed command (`Accounting`).
"""
from __future__ import annotations

import json
import logging
import math
import tempfile
import time
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np

from alfs.errors import ConfigError, LinkError

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[3]
DEMO_SESSION = REPO_ROOT / "session" / "demo.toml"
REST_S = 2.5
COUNTDOWN_S = 3.0


@dataclass
class Accounting:
    """What the simulators produced against what the recording holds (the demo's "nothing was lost")."""

    conversions_produced: int = 0
    conversions_recorded: int = 0
    conversions_missing: list = field(default_factory=list)
    emg_sent: int = 0
    emg_recorded: int = 0
    commands: int = 0
    commands_armed: int = 0
    writes: int = 0
    device_received: int = 0
    superseded: int = 0
    held: int = 0
    writes_unmatched: int = 0
    above_cap: int = 0
    in_flight_at_end: int = 0
    emg_before_inlet: int = 0
    device_zeroings: int = 0
    device_zeroings_nonzero: int = 0

    @property
    def ok(self) -> bool:
        return (not self.conversions_missing and self.conversions_recorded == self.conversions_produced
                and self.emg_recorded == self.emg_sent and self.writes == self.device_received
                and self.writes_unmatched == 0 and self.above_cap == 0 and self.superseded >= 0
                and self.device_zeroings_nonzero == 0)

    def lines(self) -> list[str]:
        out = [f"  sensor: {self.conversions_recorded} of {self.conversions_produced} conversions the simulated "
               f"board produced are in the recording" + (f" (missing: {self.conversions_missing[:5]}...)"
                                                          if self.conversions_missing else "")
               + f" ({self.in_flight_at_end} still in its UART when it was frozen at the end)",
               f"  EMG: {self.emg_recorded} of {self.emg_sent} samples the simulated amplifier sent are in the "
               f"recording ({self.emg_before_inlet} sent before the session's inlet connected)",
               f"  stimulation: {self.commands} governed commands ({self.commands_armed} while armed); "
               f"{self.writes} written to the stimulator = {self.device_received} received by it (plus "
               f"{self.device_zeroings} zeroing updates of the driver's stop); "
               f"{self.superseded} replaced by a newer command before the writer took it (by design: the "
               f"newest wins); {self.held} not written again because the device already held them (unchanged "
               f"within its hold time); {self.writes_unmatched} writes without their command; {self.above_cap} above a cap"]
        return out


@dataclass
class DemoResult:
    """Everything a demo run leaves (the CLI prints it; the end-to-end tests check it)."""

    summary: object
    accounting: Accounting
    paths: dict
    schedule: object
    stimulator: object
    t_release_s: float
    control: object
    profile: object
    caps: dict
    settings: object

    def device_updates(self):
        """(t_s (n,), currents (n, channels)) of every setpoint update the stimulating device received."""
        return device_updates(self.stimulator, len(self.profile.channels))


def demo_source_id(base: str) -> str:
    """The demo's EMG source id for this run: the session file's plus the process id and a random tag."""
    import os
    import uuid
    return f"{base}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def demo_schedule(period_s: float, duration_s: float, seed: int):
    from alfs.session.sim_cycle import CycleSchedule
    n = int(math.ceil((duration_s + 5.0) / period_s)) + 2
    return CycleSchedule.varied(period_s, n, 0.03, seed=seed, rest_s=REST_S)


class VoluntaryActivation:
    """The simulated person's own activation: a fraction of the tables' required activation at the schedule's
    phase, in step with the simulated sensor (simulated time = host time - `t_release_s`)."""

    def __init__(self, tables, schedule, fraction: float, muscles):
        self.schedule = schedule
        self.fraction = float(fraction)
        ph = np.append(tables.phase_pct, 100.0)
        act = np.vstack([tables.activation, tables.activation[:1]])
        self._ph, self._act = ph, act
        self.t_release_s = None
        self.n = len(muscles)

    def __call__(self, t_s):
        t = np.asarray(t_s, float)
        out = np.zeros((len(t), self.n))
        if self.t_release_s is None:
            return out
        phase = self.schedule.phase_at(t - self.t_release_s)
        ok = ~np.isnan(phase)
        for j in range(self.n):
            out[ok, j] = self.fraction * np.interp(phase[ok], self._ph, self._act[:, j])
        return out


def run_demo(duration_s: float = 20.0, out_dir=None, plain: bool | None = None, seed: int = 1,
             voluntary_fraction: float = 0.4, stream=None, keys=None, progress=True, fusion: str | None = None,
             report: bool = True, changes: dict | None = None, injector=None, during=None,
             stimulator: str = "rehastim2-sim", lsl_out: bool = False, mvc_step: bool = False,
             mvc_contract_s: float = 2.0, mvc_rest_s: float = 0.5) -> DemoResult:
    """Run the demo (module docstring); returns a DemoResult.

    `changes` ({(section, key): value}) alter the demo session file's settings, `injector` plans faults,
    `during(session, elapsed_s)` is called by the operator loop every 0.1 s (tests: re-arm, knobs).
    `stimulator`: "rehastim2-sim" (the simulated RehaStim2 process, through the real driver) or "sim".
    """
    import sys

    from alfs.calibration.record import CalibrationRecord
    from alfs.emg.lsl_source import EmgStreamSpec, LslEmgSource
    from alfs.link import SensorLink
    from alfs.model.parameters import MUSCLE_NAMES
    from alfs.session.control import load_control
    from alfs.session.operator import run_operator
    from alfs.session.runner import LiveSession
    from alfs.session.settings import SessionSettings
    from alfs.session.view import Screen
    from alfs.sim.emg_amplifier import EmgSignalModel, SimulatedEmgAmplifier
    from alfs.sim.sensor import SimulatedSensor
    from alfs.stim.profile import load_profile
    from alfs.stim.sim import SimStimulator

    stream = stream or sys.stdout
    if not duration_s > 0:
        raise ConfigError(f"--duration-s: expected a positive number of seconds, got {duration_s!r}")
    settings = SessionSettings.load(DEMO_SESSION)
    # a source id of this run only: two demos on one machine (or a demo beside a test) must not see each
    # other's simulated amplifier (the session would rightly call the second outlet an impostor)
    settings = settings.replace("emg", source_id=demo_source_id(settings.emg.source_id))
    if fusion is not None:
        settings = settings.replace("control", fusion=fusion)
    if changes:
        settings = settings.changed(changes)
    out = Path(out_dir) if out_dir else REPO_ROOT / "out" / "demo" / datetime.now().strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    rec_path = out / "session.h5"
    screen = Screen(stream, live=None if plain is None else not plain)
    say = screen.message
    say(f"alfs demo: the live FES session with every device simulated, {duration_s:g} s; output in {out}")
    control = _load_control_with_progress(settings, stream, progress, load_control)
    profile = load_profile(settings.path(settings.stimulation.profile))
    record = CalibrationRecord.load(settings.path(settings.sensor.calibration))
    n_mvc = len(profile.emg.channels) if mvc_step else 0
    mvc_total_s = n_mvc * (mvc_contract_s + mvc_rest_s) + (1.0 if mvc_step else 0.0)
    schedule = demo_schedule(control.period_s, duration_s + COUNTDOWN_S + REST_S + mvc_total_s, seed)
    voluntary = VoluntaryActivation(control.tables, schedule, voluntary_fraction, MUSCLE_NAMES)
    mvc = profile.emg.mvc()
    from alfs.emg.units import volts_per_unit
    per_v = volts_per_unit(profile.emg.units or "V", f"profile {profile.source} [emg] units")
    chan_muscles = {c.channel - 1: c.muscle for c in profile.emg.channels}
    rms = tuple(mvc[chan_muscles[i]] * per_v / math.sqrt(2 / math.pi) for i in range(6))
    paths = {"recording": rec_path, "out": out, "truth": out / "sim_truth.csv"}
    with tempfile.TemporaryDirectory(prefix="alfs-demo-") as tmp:
        tmp = Path(tmp)
        schedule.write_profile(tmp / "pushes.csv", control.cycle)
        truth = out / "sim_truth.csv"          # the simulated board's own log of every conversion (kept)
        with SimulatedSensor(realtime=True, hold=True, seed=seed, profile_csv=tmp / "pushes.csv",
                             truth_log=truth) as sim:
            link = SensorLink(sim.port)
            link.open()
            amp = SimulatedEmgAmplifier(voluntary, name=settings.emg.stream_name,
                                        source_id=settings.emg.source_id,
                                        channels=tuple(chan_muscles[i] for i in range(6)),
                                        model=EmgSignalModel(mvc_rms_v=rms, seed=seed))
            amp.start()
            emg = None
            session = None
            device = None
            try:
                if stimulator == "sim":
                    stim = device = SimStimulator()
                elif stimulator == "rehastim2-sim":
                    from alfs.sim.rehastim2 import SimulatedRehaStim2
                    from alfs.stim.stimulator import from_spec
                    device = SimulatedRehaStim2(folder=out).start()
                    stim = from_spec(f"rehastim2:{device.port}")
                    settings = settings.replace("stimulation", stimulator=f"rehastim2:{device.port}")
                else:
                    raise ConfigError(f"demo stimulator {stimulator!r}: expected 'rehastim2-sim' or 'sim'")
                emg = LslEmgSource(EmgStreamSpec(settings.emg.stream_name, settings.emg.source_id,
                                                 settings.emg.host or None, 6, 2000.0),
                                   resolve_timeout_s=settings.emg.timeout_s,
                                   channel_names=tuple(chan_muscles[i] for i in range(6))).open()
                amp_first = [amp.samples_sent]      # sent before the inlet connected (never received)
                sim.release()
                voluntary.t_release_s = time.monotonic()
                from alfs.session.faults import NO_FAULTS
                session = LiveSession(settings, profile, record, control, link, rec_path, emg=emg,
                                      stimulator=stim, out=say, session_text=settings.to_toml(),
                                      injector=injector or NO_FAULTS, lsl_out=lsl_out)
                session.start()
                if mvc_step:          # the simulated person contracts each muscle fully when asked
                    from alfs.session.mvc import run_mvc_step
                    from alfs.sim.emg_amplifier import constant_activation
                    names = tuple(chan_muscles[i] for i in range(6))
                    time.sleep(1.0)   # the EMG stage's first window (not ready before)
                    try:
                        session.mvc = run_mvc_step(
                            session, contract_s=mvc_contract_s, rest_s=mvc_rest_s,
                            before_contract=lambda m: amp.set_activation([1.0 if n == m else 0.0 for n in names]),
                            after_contract=lambda m: amp.set_activation(constant_activation(0.0, 6)))
                    finally:
                        amp.set_activation(voluntary)

                def drain():          # zero, freeze the board and the amplifier, record what is in flight
                    session.quiesce("demo end")
                    amp.stop_stream()
                    sim.pause()
                    deadline = time.monotonic() + 6.0
                    while time.monotonic() < deadline:
                        time.sleep(0.1)
                        if emg.stats["samples"] >= amp.samples_sent - amp_first[0] and \
                                session.loop.stats.emg_samples >= emg.stats["samples"]:
                            break
                    time.sleep(0.3)

                with screen:
                    summary, reason = run_operator(session, screen, keys, duration_s=duration_s + COUNTDOWN_S,
                                                   auto_arm_s=COUNTDOWN_S, before_stop=drain, during=during,
                                                   keys_end="warn")
            finally:
                if session is not None:
                    session.stop("demo end")
                if emg is not None:
                    emg.close()
                amp.close()
                link.close()
                if device is not None and hasattr(device, "stop") and not isinstance(device, SimStimulator):
                    device.stop()
        acc = account(rec_path, truth, amp, device, session.governor)
        caps = dict(session.governor.caps) if session.governor is not None else {}
    if report:
        from alfs.session.report import write_report
        paths.update(write_report(rec_path, out))
    return DemoResult(summary, acc, paths, schedule, device, voluntary.t_release_s, control, profile, caps, settings)


def _load_control_with_progress(settings, stream, progress, load_control):
    if not progress:
        return load_control(settings)
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    console = Console(file=stream)
    with Progress(TextColumn("control tables"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TimeElapsedColumn(), console=console, transient=True, disable=not console.is_terminal) as bar:
        task = bar.add_task("tables", total=None)

        def cb(done, total):
            bar.update(task, completed=done, total=total)
        return load_control(settings, progress=cb)


def device_updates(device, n_channels: int):
    """(t_s, currents (n, channels)) of the setpoint updates the simulated device logged receiving."""
    if hasattr(device, "received"):              # in-process simulated stimulator
        w = [x for x in device.received if x.what == "write"]
        return (np.array([x.t_s for x in w]),
                np.array([[sp.current_ma for sp in x.setpoints] for x in w]).reshape(-1, n_channels))
    ev = [e for e in device.events("rx") if e.get("cmd") == "StartChannelListMode"]
    return (np.array([e["t_s"] for e in ev]),
            np.array([[c["current_ma"] for c in e["channels"]] for e in ev], float).reshape(-1, n_channels))


def account(rec_path, truth_csv, amp, device, governor) -> Accounting:
    """Compare the recording with the simulators' own logs (module docstring).

    Sensor: every conversion the simulated board read out (its truth log) up to the last one received is in
    sensor/samples (those after it were still in the UART when the board was frozen: counted apart). EMG:
    every sample the amplifier pushed from the first one the inlet received (LSL gives a new inlet no
    history) is in emg/samples. Commands: each driver write matches a governed command, the device logged
    as many writes as the recording, none above its cap.
    """
    from alfs.recording.reader import open_recording

    acc = Accounting()
    rows = np.genfromtxt(truth_csv, delimiter=",", names=True)
    with open_recording(rec_path) as r:
        s = r.table("sensor/samples")
        flags = s.column("flags")
        got = {(int(c), int(q)) for c, q, f in zip(s.column("chip"), s.column("seq"), flags) if not (int(f) & 1)}
        ready = {(int(c), int(i) & 0xFFFF): float(u) for c, i, u, co in
                 zip(rows["chip"], rows["index"], rows["ready_us"], rows["clocked_out"]) if co}
        last = max((ready[k] for k in got if k in ready), default=-1.0)
        produced = {k for k, u in ready.items() if u <= last}
        acc.conversions_produced = len(produced)
        acc.conversions_recorded = len(produced & got)
        acc.conversions_missing = sorted(produced - got)[:20]
        acc.in_flight_at_end = len(ready) - len(produced)
        e = r.table("emg/samples")
        acc.emg_recorded = len(e)
        if len(e):
            fs = amp.model.rate_hz
            first_k = int(round((float(e.column("lsl_time_s")[0]) - amp.t0_s) * fs))
            acc.emg_sent = int(amp.samples_sent - first_k)
            acc.emg_before_inlet = first_k
        cmds = r.table("stim/commands")
        state = cmds.column("state")
        acc.commands = len(cmds)
        acc.commands_armed = int(sum(1 for x in state if _text(x) == "armed"))
        acks = r.table("stim/acks")
        acc.writes = len(acks)
        acc.writes_unmatched = int(np.sum(acks.column("tick_index") < 0)) if len(acks) else 0
        caps = profile_caps_ma(governor.profile, governor.limits) if governor is not None else None
        if caps is not None and len(acks):
            acc.above_cap = int(np.sum(acks.column("acknowledged_ma") > caps[None, :] + 1e-9))
        n_ch = len(governor.channels) if governor is not None else 0
        dev_t, dev_i = device_updates(device, n_ch)
        # each driver write must be received by the device while the write was in progress, with its values;
        # updates outside any write are the driver's stop() zeroing (must be all zero)
        matched = np.zeros(len(dev_t), bool)
        ws, we = acks.column("write_start_s"), acks.column("write_end_s")
        ok = acks.column("ok")
        cur = acks.column("acknowledged_ma")
        for k in range(len(acks)):
            if not ok[k]:
                continue
            cand = np.flatnonzero((dev_t >= ws[k]) & (dev_t <= we[k]) & ~matched)
            hit = [c for c in cand if np.array_equal(dev_i[c], cur[k])]
            if hit:
                matched[hit[0]] = True
        acc.device_received = int(matched.sum())
        acc.device_zeroings = int((~matched).sum())
        acc.device_zeroings_nonzero = int(np.sum(np.any(dev_i[~matched] > 0, axis=1))) if len(dev_i) else 0
        if caps is not None and len(dev_i):
            acc.above_cap += int(np.sum(dev_i > caps[None, :] + 1e-9))
    acc.held = int(getattr(governor, "writes_held", 0)) if governor is not None else 0
    acc.superseded = acc.commands_armed - acc.writes - acc.held
    return acc


def profile_caps_ma(profile, limits) -> np.ndarray:
    """Per channel of `profile` (its order), the highest current the device may deliver, recomputed from the
    profile and the device limits by the rule of docs/stimulation.md, independently of the governor's own
    caps (the numbers under test): current modulation min(max comfortable, max charge / pulse width, device
    maximum); pulse-width modulation the fixed current (the width carries the intensity). Floored to the
    device's current step (it cannot deliver a fraction of it)."""
    out = []
    step = float(limits.current_step_ma)
    for c in profile.channels:
        if profile.modulation == "current":
            cap = min(float(c.max_comfortable_ma), float(limits.current_ma[1]))
            if c.max_charge_uc is not None:
                cap = min(cap, float(c.max_charge_uc) * 1000.0 / float(c.pulse_width_us))
        else:
            cap = min(float(c.current_ma), float(limits.current_ma[1]))
        out.append(np.floor(cap / step + 1e-9) * step)
    return np.array(out)


def _text(x):
    return x.decode() if isinstance(x, bytes) else str(x)
