"""`alfs sim-sensor`: run the simulated ALFS board (firmware on simavr, modelled HX711s) until Ctrl-C.

Paced to real time by default, as the board is (`--fast` runs it as fast as the machine can, about
15x real time here: for scripts that only need data). Board faults, supply voltage and an EEPROM
image (so a board id set with `alfs set-board-id` survives a restart) are options.

`--pushes` plays the reference propulsion cycle (the default cycle the session's tables are built from,
`alfs.control.reference_cycle.default_cycle`, scheduled by `alfs.session.sim_cycle.CycleSchedule` as
`alfs demo` does): whenever a program opens the port the simulated person rests for `--rest-s` (the
session's re-tare) and then pushes, so an `alfs session` against this board stimulates
(docs/simulator.md, "A session on the simulated devices").
"""
import logging
import math
import signal
import tempfile
import threading
from pathlib import Path

from alfs.cli.options import float_range, fraction, non_negative_int, positive_int
from alfs.errors import ConfigError

log = logging.getLogger(__name__)

PUSHES_DEFAULT_S = 1800.0
"""How long `--pushes` goes on by default (30 min of cycles after each open), unless --cycles."""
PROFILE_STEP_S = 0.004
"""Row spacing of the generated load profile (the harness interpolates linearly; 250 rows per second)."""


def register(subparsers):
    p = subparsers.add_parser(
        "sim-sensor", help="run the simulated sensor (firmware on a simulated Uno) and print its port",
        description="Run the product firmware on the simulated Uno with two modelled HX711/load cells. "
                    "Prints the serial port to open (as /dev/rfcomm0 on real hardware) and the control "
                    "socket (forces, faults: docs/simulator.md), runs until Ctrl-C. Paced to real time "
                    "unless --fast. --pushes plays the reference propulsion cycle for alfs session.")
    pace = p.add_mutually_exclusive_group()
    pace.add_argument("--realtime", action="store_true", help="pace the simulation to the wall clock (the default)")
    pace.add_argument("--fast", action="store_true", help="run as fast as the machine can (~15x real time)")
    p.add_argument("--rates-hz", nargs=2, type=float_range(0.1, 1000.0), metavar=("A", "B"), default=(80.0, 93.4),
                   help="conversion rates of HX711 #0 and #1 (default 80.0 93.4; 10.8 = a board with RATE low)")
    p.add_argument("--fault", action="append", default=[], metavar="CHIP:KIND",
                   help="a board fault from the start: KIND dout_low, dout_high, unpowered or unplugged; repeatable")
    p.add_argument("--vcc-v", type=float_range(1.8, 5.5), default=5.0,
                   help="supply voltage the firmware measures, 1.8..5.5 V (default 5.0)")
    p.add_argument("--eeprom", metavar="FILE", help="EEPROM image (board id) kept across runs")
    forces = p.add_mutually_exclusive_group()
    forces.add_argument("--profile", metavar="CSV", help="load profile t_s,tangential_n,radial_n")
    forces.add_argument("--pushes", action="store_true",
                        help="play the reference propulsion cycle: each time a program opens the port, --rest-s "
                             "unloaded (the session's re-tare), then pushes")
    p.add_argument("--period-s", type=float_range(0.4, 5.0), default=None,
                   help="with --pushes: cycle period, s (default: the reference cycle's, 0.8)")
    p.add_argument("--spread", type=fraction, default=0.03,
                   help="with --pushes: cycle-to-cycle variability, each period uniform in period*(1 +- spread) "
                        "(default 0.03, as alfs demo)")
    p.add_argument("--rest-s", type=float_range(1.0, 120.0), default=8.0,
                   help="with --pushes: seconds unloaded after the port is opened, before the first push "
                        "(default 8: the session's start-up checks and its 1 s re-tare)")
    p.add_argument("--cycles", type=positive_int, default=None,
                   help=f"with --pushes: number of cycles after each open (default: {PUSHES_DEFAULT_S / 60:g} min "
                        f"of them), then unloaded")
    p.add_argument("--elf", help="firmware ELF (default .pio/build/uno_offline/firmware.elf)")
    p.add_argument("--link", metavar="PATH", help="also make PATH a symlink to the port")
    p.add_argument("--truth-log", metavar="CSV", help="write every modelled conversion to this CSV")
    p.add_argument("--seed", type=non_negative_int, default=1, help="noise seed (default 1; with --pushes also "
                                                                      "the cycle durations')")
    p.set_defaults(func=run)


def write_pushes_profile(path, period_s, cycles, spread, rest_s, seed) -> tuple[float, int]:
    """The load profile of `--pushes`: `cycles` reference cycles after `rest_s` unloaded; returns the
    period used (s) and the number of cycles."""
    from alfs.control.reference_cycle import default_cycle
    from alfs.session.sim_cycle import CycleSchedule

    cycle = default_cycle()
    period = float(period_s) if period_s is not None else float(cycle.period_s)
    n = int(cycles) if cycles is not None else int(math.ceil(PUSHES_DEFAULT_S / period))
    schedule = CycleSchedule.varied(period, n, spread, seed=seed, rest_s=rest_s)
    schedule.write_profile(path, cycle, step_s=PROFILE_STEP_S)
    return period, n


def run(args) -> int:
    from alfs.sim.sensor import CHIP_FAULTS, SimulatedSensor

    faults = {}
    for item in args.fault:
        chip, _, kind = item.partition(":")
        if chip not in ("0", "1") or kind not in CHIP_FAULTS:
            raise ConfigError(f"--fault: expected CHIP:KIND with CHIP 0 or 1 and KIND one of "
                              f"{', '.join(CHIP_FAULTS)}, got {item!r}")
        faults[int(chip)] = kind
    if not args.pushes:
        given = [flag for flag, value in (("--period-s", args.period_s), ("--cycles", args.cycles)) if value is not None]
        if given:
            raise ConfigError(f"{', '.join(given)}: only with --pushes")
    if args.fast:
        log.info("--fast: the simulation runs as fast as it can (about 15x real time)")
    tmp = tempfile.TemporaryDirectory(prefix="alfs-sim-sensor-") if args.pushes else None
    profile, pushes_text = args.profile, ""
    if args.pushes:
        profile = Path(tmp.name) / "pushes.csv"
        period, n = write_pushes_profile(profile, args.period_s, args.cycles, args.spread, args.rest_s, args.seed)
        pushes_text = (f"pushes: the reference cycle, {n} cycles of {period:g} s (+-{args.spread * 100:g} %), "
                       f"starting {args.rest_s:g} s after each open of the port")
    sensor = SimulatedSensor(rates_hz=tuple(args.rates_hz), realtime=not args.fast, seed=args.seed,
                             profile_csv=profile, truth_log=args.truth_log, elf=args.elf,
                             port_link=args.link, faults=faults, vcc_v=args.vcc_v, eeprom=args.eeprom,
                             profile_from_open=args.pushes)
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        with sensor:
            print(sensor.port, flush=True)
            if args.link:
                print(f"(linked as {args.link})", flush=True)
            print(f"control socket: {sensor.control_path} (one command per line, e.g. `force 30 10`, "
                  f"`dead 1 1`, `vcc 4.4`, `link 0`: docs/simulator.md)", flush=True)
            if pushes_text:
                print(pushes_text, flush=True)
            try:
                while not stop.wait(0.5):
                    if not sensor.running:
                        raise ConfigError(f"the simulated Uno stopped: {sensor.stderr_text.strip()}")
            except KeyboardInterrupt:
                pass
        stats = sensor.final_stats or {}
        for chip in stats.get("chips", []):
            log.info("chip %d: %d samples, worst SCK high %.1f us", chip["chip"], chip["samples_produced"],
                     chip["worst_sck_high_us"])
    finally:
        signal.signal(signal.SIGTERM, previous)
        if tmp is not None:
            tmp.cleanup()
    return 0
