"""The faults of issue 12, each a `Scenario`: how it is produced on the simulated hardware, what must name it.

Onsets are host CLOCK_MONOTONIC times taken just before the device got the change (the knob's round trip
follows), or the device's own log time of the knob, or the host's first firing of an injection point: never
later than the fault really began, so a measured time to zero is never flattered.
"""
from __future__ import annotations

import os
import signal
import time

from campaign import Scenario

# -- sensor link ---------------------------------------------------------------------------------------------


def _t(fn):
    t = time.monotonic()
    fn()
    return t


def bt_drop(ctx):
    return _t(lambda: ctx.rig.sensor.set_link(False))


def bt_back(ctx):
    return _t(lambda: ctx.rig.sensor.set_link(True))


def byte_errors(ctx):
    return ctx.rig.link.set_errors(0.01)


def byte_errors_off(ctx):
    return ctx.rig.link.set_errors(0.0)


def stall_400ms(ctx):
    return _t(lambda: ctx.rig.sensor.stall(400))


def chip_dead(ctx):
    return _t(lambda: ctx.rig.sensor.set_dead(0, True))


def chip_alive(ctx):
    return _t(lambda: ctx.rig.sensor.set_dead(0, False))


def saturate_radial(ctx):
    return ctx.rig.player.override_channel(1, 2500.0)      # beyond the 24-bit range (~1900 N, docs/simulator.md)


def player_resume(ctx):
    return _t(ctx.rig.player.resume)


def watchdog_reset(ctx):
    # the main loop hangs for 1.5 s: the firmware's watchdog (0.5 s interrupt, then reset) reboots the board
    # after ~1 s: a new boot, the sequence numbers and the device clock start again
    return _t(lambda: ctx.rig.sensor.stall(1500))


# -- EMG -------------------------------------------------------------------------------------------------------
def emg_stop(ctx):
    return _t(ctx.rig.amp.stop_stream)


def emg_resume(ctx):
    return _t(ctx.rig.amp.resume_stream)


def emg_flat(ctx):
    return _t(lambda: ctx.rig.amp.set_flat(0, True))


def emg_unflat(ctx):
    return _t(lambda: ctx.rig.amp.set_flat(0, False))


def emg_clock_jump(ctx):
    return _t(lambda: ctx.rig.amp.clock_jump(5.0))


def emg_clock_back(ctx):
    return _t(lambda: ctx.rig.amp.clock_jump(-5.0))


def emg_impostor(ctx):
    return _t(lambda: ctx.rig.amp.set_impostor(True))


def emg_impostor_gone(ctx):
    return _t(lambda: ctx.rig.amp.set_impostor(False))


# -- stimulator ------------------------------------------------------------------------------------------------
def knob(what, **kw):
    def f(ctx):
        return ctx.rig.stim_knob(what, **kw)
    f.__name__ = f"knob({what})"
    return f


# -- host ------------------------------------------------------------------------------------------------------
def inject(point, value=float("nan")):
    def f(ctx):
        return ctx.host_inject(point, value, name=point)
    return f


def sigterm(ctx):
    return ctx.host.signal(signal.SIGTERM)


def sigkill(ctx):
    return ctx.host.signal(signal.SIGKILL)


def stop_key(ctx):
    """q, typed after the operator loop has printed its plain line (once a second, at the start of an
    iteration, then it looks for keys) and at a moment current flows (`Ctx.flowing_moment`: the stop key ends
    the session, so the scenario cannot be repeated if it found a pause of the stimulation). The operator
    loop's key latency is what the bound must cover: it is measured from the key press."""
    for _ in range(5):
        n = len(ctx.host.lines)
        deadline = time.monotonic() + 3.0
        while len(ctx.host.lines) == n and time.monotonic() < deadline:
            time.sleep(0.002)
        time.sleep(0.02)
        if ctx.flowing_moment(timeout_s=0.9):
            break
    return ctx.host.key("q")


stop_key.times_itself = True


def fill_disk(ctx):
    """Fill the tmpfs the recording is on; the onset is when the filling began (the disk is full some ms later:
    counting from the start never flatters the time to zero)."""
    path = ctx.data["disk"] / "filler.bin"
    block = b"\0" * (1 << 20)
    t = time.monotonic()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        while True:
            try:
                n = os.write(fd, block)
            except OSError:
                break
            if n < len(block):
                break
    finally:
        os.close(fd)
    ctx.data["t_full"] = time.monotonic()
    return t


BOTH = ("rehastim2", "canopen")
RS2 = ("rehastim2",)
CAN = ("canopen",)

SENSOR = [
    Scenario("sensor_bt_drop", "Sensor link: Bluetooth drop (port vanishes), then reconnect", "sensor",
             bt_drop, ("stale_force",), r"(?i)link|bluetooth|port|connect", restore=bt_back, hold_s=0.6,
             recovery=True, detection="link read error / no sample for stale_ms"),
    Scenario("sensor_byte_errors", "Sensor link: 1 % of bytes corrupted, dropped or inserted (3 s)", "sensor",
             byte_errors, (), "", limit="none", restore=byte_errors_off, hold_s=3.0, message_expected=False,
             detection="frame CRC (bad frames dropped, never used)"),
    Scenario("sensor_stall", "Sensor link: stall with the port open (firmware loop hung 400 ms)", "sensor",
             stall_400ms, ("stale_force",), r"(?i)force|sensor", hold_s=0.6, recovery=True,
             detection="no sample for stale_ms"),
    Scenario("sensor_hx711_timeout", "Sensor: HX711 stops converting (chip timeout flag)", "sensor",
             chip_dead, ("stale_force",), r"(?i)time ?out|timed out|HX711|chip", restore=chip_alive,
             hold_s=0.5, recovery=True, detection="TIMEOUT flag in the sample"),
    Scenario("sensor_saturation", "Sensor: saturated channel (radial beyond the 24-bit range)", "sensor",
             saturate_radial, ("force_invalid",), r"(?i)saturat", restore=player_resume, hold_s=0.4,
             recovery=True, detection="SATURATED flag in the sample"),
]
SENSOR_RESET = Scenario(
    "sensor_reset", "Sensor: the board resets mid-session (watchdog reboot, sequence restart)", "sensor",
    watchdog_reset, ("stale_force", "sensor_reset"), r"(?i)reset|reboot|restart|force|sensor", hold_s=2.6,
    recovery=True,
    detection="no sample for stale_ms; new IDENTIFY")

EMG = [
    Scenario("emg_stream_stops", "EMG: the LSL stream stops", "emg", emg_stop, ("stale_emg",), r"(?i)EMG",
             restore=emg_resume, hold_s=0.6, recovery=True, detection="no EMG chunk for [emg] stale_ms"),
    Scenario("emg_channel_flat", "EMG: one channel flat (electrode off)", "emg", emg_flat, ("emg_flat",),
             r"(?i)flat|electrode", restore=emg_unflat, hold_s=1.0, recovery=True,
             detection="peak-to-peak < 1 uV over flat_window_s"),
    Scenario("emg_clock_jump", "EMG: the stream's clock jumps (+5 s)", "emg", emg_clock_jump,
             ("emg_clock", "emg_source_changed", "emg_invalid", "stale_emg"),
             r"(?i)clock|time", restore=emg_clock_back, hold_s=0.6, recovery=True,
             detection="EMG source: sample times vs arrival"),
    Scenario("emg_impostor", "EMG: a second outlet with the same name and source id appears", "emg",
             emg_impostor, ("emg_source_changed",), r"(?i)impostor|second|another|ambiguous|same",
             restore=emg_impostor_gone,
             hold_s=0.8, recovery=True, detection="EMG source: LSL resolver sees two outlets"),
]

STIM_RS2 = [
    Scenario("stim_nack", "Stimulator: NACK (one update answered 'busy')", "stimulator", knob("error -8 1"),
             ("stimulator_nack",), r"(?i)refus|nack|busy", hold_s=0.3, stimulators=RS2,
             detection="driver: ack with an error code"),
    Scenario("stim_nack_burst", "Stimulator: NACK burst (3 commands answered 'parameter error', the stop too)",
             "stimulator", knob("error -2 3"), ("stimulator_nack",), r"(?i)refus|nack|parameter", hold_s=0.3,
             stimulators=RS2, detection="driver: ack with an error code"),
    Scenario("stim_error", "Stimulator: the device reports a stimulation error (electrode)", "stimulator",
             knob("stim-error -2"), ("stimulator_error",), r"(?i)electrode|error", hold_s=0.3, stimulators=RS2,
             detection="device zeroes itself; driver: StimulationError"),
    Scenario("stim_silence", "Stimulator: silence (no replies)", "stimulator", knob("silent on"),
             ("stimulator_silent",), r"(?i)answer|silent", restore=knob("silent off"), hold_s=0.4,
             stimulators=RS2, detection="driver: no ack within its timeout"),
    Scenario("stim_corrupt", "Stimulator: corrupted replies (checksum)", "stimulator", knob("corrupt tx 3"),
             ("stimulator_corrupt",), r"(?i)garbled|checksum|corrupt", hold_s=0.3, stimulators=RS2,
             detection="driver: reply checksum"),
]
STIM_CAN = [
    Scenario("can_nack", "Stimulator (CANopen): the node answers every SDO with an abort (error replies)",
             "stimulator", knob("error_replies", on=True), (), "", limit="none",
             restore=knob("error_replies", on=False), hold_s=0.5, stimulators=CAN, message_expected=False,
             detection="none needed: setpoints go by PDO, SDO only at open/re-arm"),
    Scenario("can_emcy", "Stimulator (CANopen): EMCY from the node", "stimulator", knob("emcy"),
             ("stimulator_error",), r"(?i)emcy|emergency", hold_s=0.3, stimulators=CAN,
             detection="node zeroes itself; driver: EMCY"),
    Scenario("can_silence", "Stimulator (CANopen): the node goes silent", "stimulator", knob("silence", on=True),
             ("stimulator_silent", "stimulator_error"), r"(?i)heartbeat|answer|silent",
             restore=knob("silence", on=False), hold_s=0.4, stimulators=CAN,
             detection="driver: node heartbeat missing 60 ms"),
    Scenario("can_heartbeat", "Stimulator (CANopen): the node's heartbeat goes missing", "stimulator",
             knob("heartbeat", on=False), ("stimulator_silent", "stimulator_error"), r"(?i)heartbeat",
             restore=knob("heartbeat", on=True), hold_s=0.4, stimulators=CAN,
             detection="driver: node heartbeat missing 60 ms"),
    Scenario("can_corrupt", "Stimulator (CANopen): corrupted replies (the adapter's serial line spoils 200 bytes)",
             "stimulator", knob("corrupt", burst_bytes=200, seed=12), ("stimulator_corrupt",),
             r"(?i)garbled|corrupt|spoil", restore=knob("corrupt", on=False), hold_s=0.4, stimulators=CAN,
             detection="driver: every slcan line checked; a garbled one dropped"),
    Scenario("can_bus_off", "Stimulator (CANopen): the node goes bus-off", "stimulator", knob("bus_off", on=True),
             ("stimulator_silent", "stimulator_error", "port_gone"), r"(?i)bus.?off|heartbeat",
             restore=knob("bus_off", on=False), hold_s=0.4, stimulators=CAN,
             detection="node zeroes itself; driver: heartbeat missing"),
    Scenario("can_adapter_bus_off", "Stimulator (CANopen): the host's adapter goes bus-off", "stimulator",
             knob("adapter_bus_off", on=True), ("can_adapter_error",),
             # the host's stop cannot pass a bus-off adapter: the node zeroes by its own 100 ms consumer
             # (host heartbeat / SYNC), counted from the last frame it got before the onset (docs/safety.md)
             r"(?i)bus.?off", limit="device", restore=knob("adapter_bus_off", on=False), hold_s=0.4, stimulators=CAN,
             detection="driver: the adapter's slcan error reply (BELL); node: SYNC/heartbeat lost 100 ms"),
]

HOST = [
    Scenario("host_tick_exception", "Host: exception inside the control tick", "host", inject("tick"),
             ("controller_error",), r"(?i)controller|exception", hold_s=0.3, detection="pipeline"),
    Scenario("host_controller_nan", "Host: NaN from the controller", "host", inject("controller_nan"),
             ("controller_error", "invalid_command"), r"(?i)non-finite|nan|not a number|invalid", hold_s=0.3,
             detection="pipeline"),
    Scenario("host_loop_stall", "Host: the loop stalls 500 ms (sleep in the tick)", "host",
             inject("loop_stall", 0.5), ("watchdog",), r"(?i)watchdog|stall|stopped sending", hold_s=0.7,
             detection="governor watchdog thread"),
]
STOP_KEY = Scenario("host_stop_key", "Host: the operator's stop key (q)", "host", stop_key, ("stop",),
                    r"(?i)operator|pressed q", terminal=True, hold_s=1.0, detection="operator",
                    message_expected=False)

TERMINAL = [
    Scenario("host_sigterm", "Host: SIGTERM", "host", sigterm, ("signal",), r"SIGTERM", terminal=True, hold_s=1.5,
             detection="governor signal handler"),
    Scenario("host_kill9", "Host: kill -9", "host", sigkill, (), "", limit="device", terminal=True, hold_s=1.6,
             detection="the device's own timeout", message_expected=False),
    Scenario("host_disk_full", "Host: disk full while recording (tmpfs filled)", "host", fill_disk,
             ("recorder_error",), r"(?i)disk|space|write|full", limit="recorder", terminal=True, hold_s=1.5,
             detection="recorder: free space after each flush (disk_full), else the write error", action=r"What to do:|Free disk space"),
    Scenario("stim_port_gone", "Stimulator: the port vanishes", "stimulator", knob("vanish"), ("port_gone",),
             r"(?i)port|vanish|gone", limit="device", terminal=True, hold_s=1.6, stimulators=RS2,
             detection="driver: port error; device: own watchdog"),
    Scenario("can_port_gone", "Stimulator (CANopen): the adapter vanishes", "stimulator", knob("vanish"),
             ("port_gone", "stimulator_error"), r"(?i)port|vanish|gone|adapter", limit="device", terminal=True,
             hold_s=0.8, stimulators=CAN, detection="driver: port error; node: heartbeat consumer 100 ms"),
]


#: The fast subset that the default suite runs (the full matrix takes ~4.5 min on 2 cores, more than the suite's
#: budget allows): every fault once, each stimulator at least once. A fault that applies to both stimulators runs
#: against the one named here ("both": against each); a fault of one stimulator only (NACK, EMCY, bus-off, its
#: port vanishing...) always runs. The stop key ends each shared session, so it costs nothing to run it on both.
#: The full matrix (every fault against every stimulator it applies to) runs with ALFS_CAMPAIGN_FULL=1, as
#: bench/fault_campaign_report.py does.
FAST_STIMULATOR = {
    "host_tick_exception": "rehastim2", "host_controller_nan": "canopen", "host_loop_stall": "rehastim2",
    "emg_stream_stops": "canopen", "emg_channel_flat": "rehastim2", "emg_clock_jump": "canopen",
    "emg_impostor": "rehastim2",
    "sensor_bt_drop": "canopen", "sensor_byte_errors": "rehastim2", "sensor_stall": "canopen",
    "sensor_hx711_timeout": "rehastim2", "sensor_saturation": "canopen", "sensor_reset": "rehastim2",
    "host_stop_key": "both",
    "host_sigterm": "canopen", "host_kill9": "rehastim2", "host_disk_full": "canopen",
}

FULL_ENV = "ALFS_CAMPAIGN_FULL"


def full_matrix() -> bool:
    """True when the full matrix is asked for (environment ALFS_CAMPAIGN_FULL=1)."""
    return os.environ.get(FULL_ENV, "").strip() not in ("", "0")


def in_fast_subset(sc, stimulator: str) -> bool:
    if stimulator not in sc.stimulators:
        return False
    if len(sc.stimulators) == 1:
        return True
    where = FAST_STIMULATOR.get(sc.name)
    if where is None:
        raise KeyError(f"scenario {sc.name!r} applies to {sc.stimulators} but FAST_STIMULATOR does not say where "
                       "the fast subset runs it")
    return where in ("both", stimulator)


def _select(plan, stimulator, full):
    full = full_matrix() if full is None else full
    return [sc for sc in plan if stimulator in sc.stimulators and (full or in_fast_subset(sc, stimulator))]


def shared_plan(stimulator: str, full: bool | None = None) -> list:
    """The faults one session survives, in the order they are run (the board reset last: it restarts the
    sensor's clock; the stop key ends the session). ``full`` None: the environment decides (`full_matrix`)."""
    stim = STIM_RS2 if stimulator == "rehastim2" else STIM_CAN
    plan = HOST + EMG + SENSOR + stim + [SENSOR_RESET, STOP_KEY]
    return _select(plan, stimulator, full)


def terminal_plan(stimulator: str, full: bool | None = None) -> list:
    return _select(TERMINAL, stimulator, full)


ALL = HOST + EMG + SENSOR + STIM_RS2 + STIM_CAN + [SENSOR_RESET, STOP_KEY] + TERMINAL


#: Documented deviations from the 100 ms budget (docs/safety.md L19): their own bound (ms) is asserted instead,
#: with every other assertion of the scenario; the reason names what sets the bound.
DEVIATION = {
    ("emg_stream_stops", None): (400.0, "[emg] stale_ms 250 ms must exceed the longest normal gap between EMG "
                                        "chunks: zero <= stale_ms + one amplifier block (<= 100 ms) + one 10 ms "
                                        "check + 40 ms for the write on a loaded machine"),
    ("emg_channel_flat", None): (700.0, "a channel is called flat after flat_window_s 0.5 s + one 100 ms batch, "
                                        "+ 100 ms for the check and the write on a loaded machine"),
    ("emg_impostor", None): (1000.0, "liblsl's discovery of a new outlet (hil_tests/lsl_loopback.cfg: a resolve "
                                     "wave every 100 ms waiting 50 ms; 0.03-0.5 s measured from another process, "
                                     "up to 0.66 s in the campaign on a loaded machine) + the 50 ms watch + the "
                                     "write; its samples are never used"),
}


def deviation(name: str, stimulator: str):
    """(bound_ms, reason) of a documented deviation from its class's limit, or None."""
    return DEVIATION.get((name, stimulator)) or DEVIATION.get((name, None))
