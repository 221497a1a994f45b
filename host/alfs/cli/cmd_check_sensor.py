"""`alfs check-sensor`: bench test of a wired ALFS: live counts per chip, chip faults by name, and a
press-each-cell test that says which chip moved and with which sign.

Run it over USB before adding the HC-05 (docs/firmware.md, "Bench test"). The logic is in
`alfs.sensor_check` (pure, device time); this module talks to the port, the person and, with
``--sim``, the simulated sensor (which presses its own cells).
"""
from __future__ import annotations

import logging
import sys
import threading
import time

from alfs.cli import EXIT_CHECK_FAILED
from alfs.cli.options import float_range, port_baudrate, positive_float
from alfs.errors import ConfigError, LinkError

log = logging.getLogger(__name__)

SIM_PRESS_N = 60.0       # the force the simulated "hand" applies, N
SETTLE_S = 0.3           # after a load change, before averaging (device time)
AVERAGE_S = 0.5          # averaging window (device time)


def register(subparsers):
    p = subparsers.add_parser(
        "check-sensor", help="bench test of a wired sensor: live counts, chip faults by name, press each cell",
        description="Check a wired ALFS on PORT (USB first, then the HC-05): firmware identity, supply, "
                    "each HX711's rate, noise and faults (10 SPS, DOUT stuck low/high, unplugged, saturated, "
                    "constant), then press each load cell in turn: the tool says which chip moved and with "
                    "which sign, against what the wiring must give (docs/wiring.md). Exit code 0 when "
                    "everything passed, 4 when a check did not, 2 when nothing answered on the port "
                    "(docs/cli.md).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--port", help="serial port or pyserial URL of the sensor (/dev/ttyACM0, /dev/rfcomm0, COM3)")
    src.add_argument("--sim", action="store_true", help="check the simulated sensor (it presses its own cells)")
    p.add_argument("--baudrate", type=port_baudrate, default=57600, help="UART rate (firmware: 57600)")
    p.add_argument("--health-s", type=positive_float, default=2.0,
                   help="seconds of data (device time) for the health part (default 2)")
    p.add_argument("--no-press", action="store_true", help="skip the press-each-cell test")
    p.add_argument("--sim-fault", action="append", default=[], metavar="CHIP:KIND",
                   help="with --sim: a board fault (KIND: dout_low, dout_high, unpowered, unplugged); repeatable")
    p.add_argument("--sim-rates-hz", nargs=2, type=float_range(0.1, 1000.0), metavar=("A", "B"), default=(80.0, 93.4),
                   help="with --sim: HX711 conversion rates (10.8 = a board with RATE low)")
    p.add_argument("--sim-vcc-v", type=float_range(1.8, 5.5), default=5.0,
                   help="with --sim: the supply voltage, 1.8..5.5 V")
    p.add_argument("--fast", action="store_true", help="with --sim: run the simulation as fast as it can")
    p.set_defaults(func=run)


def _parse_faults(items):
    from alfs.sim.sensor import CHIP_FAULTS
    faults = {}
    for item in items:
        chip, _, kind = item.partition(":")
        if chip not in ("0", "1") or kind not in CHIP_FAULTS:
            raise ConfigError(f"--sim-fault: expected CHIP:KIND with CHIP 0 or 1 and KIND one of "
                              f"{', '.join(CHIP_FAULTS)}, got {item!r}")
        faults[int(chip)] = kind
    return faults


class FrameBook:
    """What has arrived, by kind, with the latest device time (the clock of the whole check).

    Device time is the frames' own ``t_us``, unwrapped here (it wraps every 71.6 min; a reboot, which
    restarts it, reads as a wrap, so the clock of the check only ever advances): the check needs the
    device's clock, not its mapping to host time.
    """

    def __init__(self, link):
        from alfs.sensor_check import ChipCollector
        self.link = link
        self.identify = None
        self.status = None
        self.health = None
        self.now_us = None
        self.t_us = ([], [])
        self.values = ([], [])
        self.collectors = None
        self._ChipCollector = ChipCollector
        self._last_raw = None
        self._wraps = 0

    def _device_us(self, t_us: int) -> int:
        if self._last_raw is not None and t_us < self._last_raw - (1 << 31):
            self._wraps += 1
        elif self._last_raw is not None and t_us > self._last_raw + (1 << 31):
            return t_us + (self._wraps - 1) * (1 << 32)      # a late frame from before the wrap
        self._last_raw = t_us
        return t_us + self._wraps * (1 << 32)

    def start_collecting(self):
        self.collectors = [self._ChipCollector(0), self._ChipCollector(1)]

    def pump(self, timeout_s: float = 0.05) -> None:
        from alfs.protocol import HealthFrame, IdentifyFrame, SampleFrame, StatusFrame
        rx = self.link.read(timeout_s)
        while rx is not None:
            f = rx.frame
            t_dev = self._device_us(f.t_us) if getattr(f, "t_us", None) is not None else None
            if t_dev is not None:
                self.now_us = t_dev if self.now_us is None else max(self.now_us, t_dev)
            if isinstance(f, SampleFrame):
                if self.collectors is not None:
                    self.collectors[f.chip].add(f, t_dev)
                if not f.timeout:
                    self.t_us[f.chip].append(t_dev)
                    self.values[f.chip].append(f.value)
            elif isinstance(f, StatusFrame):
                self.status = f
            elif isinstance(f, HealthFrame):
                self.health = f
            elif isinstance(f, IdentifyFrame):
                self.identify = f
            rx = self.link.read(0)

    def wait_device_s(self, seconds: float, wall_limit_s: float, during=None) -> None:
        """Pump until the device clock has advanced `seconds` (or the wall limit passed)."""
        wall_end = time.monotonic() + wall_limit_s
        while self.now_us is None and time.monotonic() < wall_end:
            self.pump()
        start = self.now_us
        while time.monotonic() < wall_end:
            self.pump()
            if during is not None:
                during()
            if start is not None and self.now_us is not None and self.now_us - start >= seconds * 1e6:
                return

    def means(self, t0_us: int, t1_us: int):
        from alfs.sensor_check import mean_in_window
        return tuple(mean_in_window(self.t_us[c], self.values[c], t0_us, t1_us) for c in (0, 1))


IDENTIFY_WAIT_S = 2.5
"""Seconds `_identify` waits in all (the REPLY, then the IDENTIFY frame): long enough for the STATUS
frame the firmware sends every second, so a port where nothing at all decodes is known by then, and
shorter than the link's 3 s stale timeout (no "reconnecting" warning before the verdict)."""


def _identify(link, book, out):
    from alfs.protocol import CommandCode
    end = time.monotonic() + IDENTIFY_WAIT_S
    try:
        link.send_command(CommandCode.IDENTIFY, timeout_s=IDENTIFY_WAIT_S / 2)
    except LinkError as exc:
        if link.snapshot()["frames_from_device"]:      # it streams but does not answer (else: the caller says)
            print(f"  (no answer to IDENTIFY: {exc})", file=out)
    while book.identify is None and time.monotonic() < end:
        book.pump()


def _print_health(book, healths, out) -> list[str]:
    from alfs.protocol.health import CHIP_NAMES, describe_reset_cause
    from alfs.sensor_check import supply_problem
    problems = []
    h = book.health
    if h is not None and h.vcc_v:
        print(f"supply: {h.vcc_v:.2f} V (lowest {h.vcc_min_mv / 1000:.2f} V; the reading's absolute error is up to "
              f"+-9 %, see docs/firmware.md)", file=out)
        sp = supply_problem(h)
        if sp:
            problems.append(sp)
            print(f"  {sp}", file=out)
        if h.watchdog_stalls:
            print(f"  the main loop stalled {h.watchdog_stalls} time(s) for 0.5 s (watchdog interrupt)", file=out)
    else:
        print("supply: no HEALTH frame received (firmware older than 2.0?)", file=out)
    if book.status is not None:
        print(f"last reset: {describe_reset_cause(book.status.reset_cause)}", file=out)
    for ch in healths:
        rate = "-" if ch.rate_hz is None else f"{ch.rate_hz:.2f} Hz"
        fw = "-" if ch.firmware_rate_hz is None else f"{ch.firmware_rate_hz:.2f} Hz"
        counts = "-" if ch.mean_counts is None else f"{ch.mean_counts:.0f}"
        sd = "-" if ch.sd_counts is None else f"{ch.sd_counts:.0f}"
        verdict = "OK" if ch.ok else "FAULT"
        print(f"chip {ch.chip} ({CHIP_NAMES[ch.chip]}): {ch.samples} samples, rate {rate} (firmware {fw}), "
              f"counts {counts} (noise SD {sd}): {verdict}", file=out)
        for p in ch.problems:
            print(f"  {p}", file=out)
        problems += ch.problems
    return problems


def _press_steps(book, healths, steps, press, release, out) -> list[str]:
    from alfs.sensor_check import judge_press
    problems = []
    sds = [h.sd_counts for h in healths]
    for i, step in enumerate(steps, 1):
        if not healths[step.chip].ok:
            print(f"step {i}/{len(steps)} {step.label}: skipped (its chip has faults, above)", file=out)
            continue
        t_before = book.now_us
        before = book.means(t_before - int(AVERAGE_S * 1e6), t_before + 1)
        print(f"step {i}/{len(steps)} {step.instruction()}", file=out, flush=True)
        press(step, before)
        book.wait_device_s(SETTLE_S, wall_limit_s=30.0)
        t0 = book.now_us
        book.wait_device_s(AVERAGE_S, wall_limit_s=30.0)
        during = book.means(t0, book.now_us + 1)
        release(step)
        if None in before or None in during:
            msg = f"{step.label}: no samples to compare (a chip stopped sending): see the faults above"
            problems.append(msg)
            print(f"  {msg}", file=out)
            continue
        r = judge_press(step, before, during, sds)
        print(f"  {'OK' if r.ok else 'FAIL'}: {r.message}", file=out, flush=True)
        if not r.ok:
            problems.append(r.message)
        book.wait_device_s(SETTLE_S + AVERAGE_S, wall_limit_s=30.0)    # released: the next baseline
    return problems


def _interactive_press(book, out):
    """press(step, before) for a person: live counts per chip until Enter."""
    live = out.isatty() if hasattr(out, "isatty") else False

    def press(step, before):
        """Live counts until Enter; the person holds the load from then on."""
        done = threading.Event()

        def wait_enter():
            try:
                input()
            except EOFError:
                pass
            done.set()
        threading.Thread(target=wait_enter, daemon=True).start()
        print("  press and hold the cell, then press Enter (live change of the counts below)", file=out, flush=True)
        last = 0.0
        while not done.is_set():
            book.pump()
            now = book.now_us
            if now is not None and time.monotonic() - last > 0.2:
                last = time.monotonic()
                m = book.means(now - 200_000, now + 1)
                parts = [f"{name} {'-' if v is None or b is None else f'{v - b:+9.0f}'}"
                         for name, v, b in zip(("tangential", "radial"), m, before)]
                text = "  live: " + "  ".join(parts) + " counts"
                print(("\r" + text) if live else text, end="" if live else "\n", file=out, flush=True)
        if live:
            print(file=out)

    def release(step):
        print("  release it", file=out, flush=True)

    return press, release


def run(args) -> int:
    from alfs.link import SensorLink
    from alfs.link.sensor_link import silent_port_error
    from alfs.sensor_check import DEFAULT_STEPS, PressStep, summarise

    out = sys.stdout
    if not args.health_s > 0:
        raise ConfigError(f"--health-s: expected a positive number of seconds, got {args.health_s}")
    if not args.sim and (args.sim_fault or args.fast):
        raise ConfigError("--sim-fault and --fast need --sim")
    interactive = not args.sim and not args.no_press
    if interactive and not sys.stdin.isatty():
        raise ConfigError("the press-each-cell test needs a terminal (Enter at each step): run it in a terminal, "
                          "or pass --no-press for the health part only")
    sim = None
    try:
        if args.sim:
            from alfs.sim.sensor import SimulatedSensor
            sim = SimulatedSensor(realtime=not args.fast, hold=True, rates_hz=tuple(args.sim_rates_hz),
                                  faults=_parse_faults(args.sim_fault), vcc_v=args.sim_vcc_v)
            sim.start()
            port = sim.port
        else:
            port = args.port
        with SensorLink(port, args.baudrate) as link:
            if sim is not None:
                sim.release()
            book = FrameBook(link)
            _identify(link, book, out)
            silent = silent_port_error(link.snapshot(), IDENTIFY_WAIT_S, args.baudrate)
            if silent is not None:
                # nothing decodes: no chip verdict can be made (a fault flag travels in a frame)
                raise silent
            ident = book.identify
            who = "no IDENTIFY answer" if ident is None else (
                f"firmware {ident.fw_version} build {ident.build_id:08x}, board id "
                f"{f'{ident.board_id:08x}' if ident.board_id_set else 'unset (alfs set-board-id)'}")
            print(f"check-sensor: {port}: {who}", file=out, flush=True)
            # health: skip the boot settling (SETTLING samples are not counted), then collect
            book.start_collecting()
            book.wait_device_s(args.health_s, wall_limit_s=args.health_s * 3 + 10)
            book.wait_device_s(0.0, wall_limit_s=1.2)     # a STATUS/HEALTH pair comes once a second
            healths = [summarise(book.collectors[c], book.status, book.health) for c in (0, 1)]
            problems = _print_health(book, healths, out)
            if not args.no_press:
                if sim is not None:
                    steps = (PressStep("tangential load cell", 0), PressStep("radial load cell", 1))
                    print(f"press test: {len(steps)} steps, not the {len(DEFAULT_STEPS)} of a real ALFS: the "
                          f"simulated board models one cell per axis (a real one has a pair per HX711, each "
                          f"cell pressed on its own: docs/wiring.md section 6)", file=out, flush=True)

                    def press(step, before):
                        force = [0.0, 0.0]
                        force[step.chip] = SIM_PRESS_N * step.sign
                        sim.set_force(*force)

                    def release(step):
                        sim.set_force(0.0, 0.0)
                else:
                    steps = DEFAULT_STEPS
                    press, release = _interactive_press(book, out)
                problems += _press_steps(book, healths, steps, press, release, out)
    finally:
        if sim is not None:
            sim.stop()
    if problems:
        print(f"check-sensor: {len(problems)} problem(s) found (above); fix them before calibrating", file=out)
        return EXIT_CHECK_FAILED
    print("check-sensor: OK", file=out)
    return 0
