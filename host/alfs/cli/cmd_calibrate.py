"""`alfs calibrate`: calibrate the ALFS with known masses (guided, or scripted).

Connects to the sensor (``--port`` or ``--sim``), records the unloaded offset, walks through the
protocol (``calibration/protocols/*.toml``), fits the counts-to-newtons matrix, prints the
paper's Table 3 and the quality figures, and saves the record (``calibration/records/``) and a
markdown report with a plot, unless a quality threshold failed (``--force`` saves it anyway,
marked as failed). See docs/calibration.md.
"""
from __future__ import annotations

import logging
import sys
import tempfile
from pathlib import Path

from alfs.cli.options import non_negative_int, port_baudrate
from alfs.cli import echo_tolerant, stdout_closed
from alfs.errors import ConfigError, LinkError

log = logging.getLogger(__name__)


def register(subparsers):
    """Add ``alfs calibrate`` to the dispatcher."""
    p = subparsers.add_parser("calibrate", help="calibrate the sensor with known masses",
                              description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--port", help="serial port or pyserial URL of the sensor (/dev/rfcomm0, COM3, a pty)")
    src.add_argument("--sim", action="store_true", help="calibrate a simulated sensor (loads placed automatically)")
    p.add_argument("--baudrate", type=port_baudrate, default=57600, help="UART rate (default 57600)")
    p.add_argument("--protocol", type=Path, default=None,
                   help="protocol file (default: calibration/protocols/paper_0_5_10_20kg.toml; "
                        "quick_sim.toml with --sim)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--yes", action="store_true", help="no prompts: every step is taken as done")
    mode.add_argument("--script", type=Path, help="answers file: one of done/skip/abort per step")
    p.add_argument("--force", action="store_true", help="save the record even if quality thresholds fail")
    p.add_argument("--out", type=Path, help="record file (default calibration/records/<sensor>_<date>.json); "
                                            "must not exist yet (a record is never overwritten)")
    p.add_argument("--report", type=Path, help="markdown report (default: the record's path with .md)")
    p.add_argument("--sensor-id", help="sensor id to record (default: the board id the firmware reports)")
    p.add_argument("--sim-seed", type=non_negative_int, default=1, help="noise seed of the simulated sensor")
    p.set_defaults(func=run)


class ConsoleOperator:
    """Prompts on the terminal and shows the live reading with a progress bar (rich)."""

    def __init__(self, console=None, input_fn=input):
        from rich.console import Console

        self.console = console or Console(stderr=True)
        self.input = input_fn
        self._progress = None
        self._task = None
        self._tare = None
        self._n = 0

    def begin(self, protocol):
        self._n = len(protocol.steps)
        self.console.print(f"[bold]Calibration protocol[/] {protocol.name}: {self._n} steps, {protocol.cycles} cycle(s)")

    def _ask(self, text):
        self.console.print(text)
        while True:
            word = self.input("[Enter] done, s skip, q abort > ").strip().lower()
            if word in ("", "d", "done", "y"):
                return "done"
            if word in ("s", "skip"):
                return "skip"
            if word in ("q", "quit", "abort"):
                return "abort"

    def tare_request(self):
        return self._ask("Remove every mass from both levers and do not touch the wheel (tare).")

    def request(self, step):
        return self._ask(f"[bold]Step {step.index}/{self._n}[/] ({step.direction}, cycle {step.cycle}): "
                         f"{step.instruction()} ({step.force_n[step.axis_index]:.2f} N), let it hang still.")

    def progress(self, step, state):
        from rich.progress import BarColumn, Progress, TextColumn

        if self._progress is None:
            self._progress = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[live]}"),
                                      console=self.console, transient=True)
            self._progress.start()
            self._task = self._progress.add_task("tare" if step is None else f"step {step.index}", total=1.0, live="")
        m = state.mean_counts
        base = self._tare if self._tare is not None else (0.0, 0.0)
        live = (f"t {m[0] - base[0]:+10.0f}  r {m[1] - base[1]:+10.0f} counts  SD {state.sd_counts[0]:4.0f}/"
                f"{state.sd_counts[1]:4.0f}  {'stable' if state.stable else state.reason or 'settling'}")
        self._progress.update(self._task, completed=state.fill, live=live)

    def _stop(self):
        if self._progress is not None:
            self._progress.stop()
            self._progress = None

    def redo(self, step, problem):
        self._stop()
        self.console.print(f"[bold red]Step {step.index} does not look right:[/] {problem}", markup=True,
                           highlight=False)
        while True:
            word = self.input("[Enter] or r: redo this step, q: abort > ").strip().lower()
            if word in ("", "r", "redo", "y"):
                return "redo"
            if word in ("q", "quit", "abort"):
                return "abort"

    def point_done(self, step, point):
        self._stop()
        if step is None:
            self._tare = point.mean_counts
        self.console.print(f"  averaged {point.n_samples[0]}/{point.n_samples[1]} samples: "
                           f"{point.mean_counts[0]:.0f} / {point.mean_counts[1]:.0f} counts")

    def end(self):
        self._stop()


#: How long to wait for the answer to the link's IDENTIFY request (it asks up to 3 times, 1 s apart).
IDENTIFY_WAIT_S = 3.5


def _device_info(link, timeout_s=IDENTIFY_WAIT_S):
    """(sensor id, firmware version string, info dict) from the IDENTIFY frame the link asked for.

    Raises
    ------
    LinkError
        Nothing at all came from the device (no IDENTIFY, no SAMPLE, no STATUS) within `timeout_s`.
    """
    from alfs.link.sensor_link import silent_port_error

    ident = link.wait_identify(timeout_s=timeout_s)
    if ident is None:
        silent = silent_port_error(link.snapshot(), timeout_s, link.baudrate)
        if silent is not None:
            raise silent
        log.warning("the sensor on %s streams but did not answer IDENTIFY: board id and firmware version unknown",
                    link.port)
        return None, "unknown", {}
    fw = f"{ident.fw_major}.{ident.fw_minor}.{ident.fw_patch}"
    info = {"fw_major": ident.fw_major, "fw_minor": ident.fw_minor, "fw_patch": ident.fw_patch,
            "build_id": f"{ident.build_id:08x}", "board_id": f"{ident.board_id:08x}",
            "baud_hundreds": ident.baud_hundreds}
    board = None if ident.board_id == 0xFFFFFFFF else f"alfs-{ident.board_id:08x}"
    return board, f"{fw}+{ident.build_id:08x}", info


def _check_outputs(args):
    """Refuse, before anything is measured, a record or report path that cannot be written."""
    from alfs.calibration.record import RECORD_DIR
    from alfs.cli.options import check_output_dir, check_output_file

    if args.out is not None:
        check_output_file(args.out, "--out")
        if args.out.exists():
            raise ConfigError(f"--out {args.out}: the file exists; a calibration record is never overwritten "
                              f"(choose another name, or move the old record away)")
        if args.report is None:
            check_output_file(args.out.with_suffix(".md"), "report (--out with .md)")
    else:
        check_output_dir(RECORD_DIR, "record folder (default of --out)")
    if args.report is not None:
        check_output_file(args.report, "--report")


def run(args):
    """Run ``alfs calibrate``; returns the exit code (errors are raised as AlfsError).

    Whatever happens once something was written (an error, Ctrl-C while the report is drawn),
    the person is told where the record and the report are, or that they were not written.
    """
    from alfs.calibration.calibrate import SavedFiles, run_calibration
    from alfs.calibration.operator import ScriptedOperator, load_script
    from alfs.calibration.protocol import DEFAULT_PROTOCOL, PROTOCOL_DIR, load_protocol
    from alfs.calibration.rig import ScheduledRig
    from alfs.calibration.source import LinkReadingSource
    from alfs.link import SensorLink

    _check_outputs(args)
    protocol_path = args.protocol or (PROTOCOL_DIR / "quick_sim.toml" if args.sim else DEFAULT_PROTOCOL)
    protocol = load_protocol(protocol_path)
    if args.script:
        operator = load_script(args.script)
    elif args.yes or args.sim:
        operator = ScriptedOperator()
    else:
        if not sys.stdin.isatty():
            raise ConfigError("standard input is not a terminal: pass --yes or --script FILE to run without prompts")
        operator = ConsoleOperator()

    files = SavedFiles()
    sim = tmp = rig = None
    try:
        if args.sim:
            try:
                from alfs.sim.sensor import SimulatedSensor
            except ImportError as exc:
                raise LinkError(f"--sim: the simulated sensor is not available ({exc}); build it with "
                                f"`make -C hil_tests/simuno`") from exc
            # loads on a timetable, written as the simulator's load profile: reproducible per --sim-seed
            rig = ScheduledRig(protocol)
            tmp = tempfile.TemporaryDirectory(prefix="alfs-calibrate-")
            profile = Path(tmp.name) / "profile.csv"
            rig.write_profile_csv(profile)
            # as fast as it runs: the rig's timetable and the stability windows are in device time
            sim = SimulatedSensor(seed=args.sim_seed, profile_csv=profile, hold=True, realtime=False)
            sim.start()
            port = sim.port
        else:
            port = args.port
        with SensorLink(port, baudrate=args.baudrate) as link:
            if sim is not None:
                sim.release()  # the port is open: the boot IDENTIFY is not lost
            board_id, fw, info = _device_info(link)
            sensor_id = args.sensor_id or board_id or ("sim" if args.sim else None)
            if sensor_id is None:
                why = ("reports no board id (EEPROM bytes 0-3 never set; `alfs set-board-id` sets one)" if info
                       else "did not answer IDENTIFY")
                raise ConfigError(f"the sensor on {port} {why}: pass --sensor-id NAME so the record names the "
                                  f"sensor it belongs to")
            result = run_calibration(LinkReadingSource(link), protocol, operator, sensor_id=sensor_id,
                                     firmware_version=fw, device_info=info,
                                     actuator=rig,
                                     record_path=args.out, report_path=args.report, force=args.force,
                                     echo=echo_tolerant, files=files)
    except BaseException as exc:
        for line in files.lines(interrupted=isinstance(exc, KeyboardInterrupt)):
            print(line, file=sys.stderr)
        raise
    finally:
        if sim is not None:
            sim.stop()
        if tmp is not None:
            tmp.cleanup()
    forced = "  (FAILED its thresholds; saved because of --force)" if not result.outcome.passed else ""
    # the paths are always said: on stderr when standard output was closed (`| head`)
    where = sys.stderr if stdout_closed() else sys.stdout
    print(f"report: {result.report_path}", file=where)
    print(f"record: {result.record_path}{forced}", file=where)
    return 0
