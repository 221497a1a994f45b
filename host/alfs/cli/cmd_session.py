"""`alfs session`: the live FES session on real devices (or acquisition only with --no-stimulation).

The session file (docs/session.md) names the sensor's calibration, the person's stimulation profile, the EMG
stream and the stimulator; the command-line options override the port, the stimulator and the recording
(the recording holds what was used). The session starts DISARMED (everything runs and is recorded,
stimulation is zero); press `a` to arm, space to pause (zero) and resume, `r` to re-tare, `q` or Ctrl-C to
stop (zero first, then the recording is closed and the summary printed).

Exit codes (docs/cli.md): 0 ended by `q` or --duration-s; 130 Ctrl-C; 128 + N a signal N (SIGHUP 129, SIGQUIT
131, SIGTERM 143: zeroed first, summary printed); 3 stopped by a fault that ends the session (the operator's
key input ended while armed, the session loop died); 2 an ordinary error, also a recording that failed (its
summary is printed from memory first).
"""
import logging
import sys
from datetime import datetime
from pathlib import Path

from alfs.cli.options import positive_float

log = logging.getLogger(__name__)


def register(subparsers):
    p = subparsers.add_parser(
        "session", help="the live FES session: force + EMG in, governed stimulation out, recorded",
        description=__doc__.splitlines()[0])
    p.add_argument("--session", metavar="FILE", help="session file (TOML, docs/session.md); see session/example.toml")
    p.add_argument("--port", default=None, help="sensor port (overrides [sensor] port), e.g. /dev/rfcomm0")
    p.add_argument("--stimulator", default=None, metavar="SPEC",
                   help="stimulator spec (overrides [stimulation] stimulator): rehastim2:/dev/ttyUSB0, "
                        "canopen:slcan:/dev/ttyACM0:node=5, sim")
    p.add_argument("--no-stimulation", action="store_true",
                   help="acquisition only: record the ALFS and EMG, no stimulator")
    p.add_argument("--record", default=None, metavar="FILE.h5",
                   help="recording to create (default session-<date-time>.h5 here; never overwritten)")
    p.add_argument("--duration-s", type=positive_float, default=None, help="stop after this long (default: until q)")
    p.add_argument("--plain", action="store_true", help="plain periodic lines even on a terminal")
    p.add_argument("--fault-plan", default=None, metavar="FILE",
                   help="inject faults as planned in FILE (testing and the fault campaign; docs/session.md)")
    p.add_argument("--list-streams", action="store_true", help="list the LSL streams visible and exit")
    p.add_argument("--mvc-step", action="store_true",
                   help="before arming, an MVC step: each muscle of the profile's EMG map in turn, 'contract X "
                        "maximally now' for 3 s, relax 2 s; the EMG is then normalised by the levels found "
                        "(refused if the EMG is flat or stale during the step)")
    p.add_argument("--allow-simulated-profile", default=None, metavar="REASON",
                   help="drive a stimulator that may be real with a profile marked simulated = true (refused "
                        "without it: a simulated participant's numbers were measured on nobody); the reason is "
                        "recorded. For bench tests without a person only")
    p.add_argument("--lsl-out", action="store_true",
                   help="also publish forces, phase and governed intensities as LSL outlets (for LabRecorder); "
                        "off by default: they are visible to every machine LSL discovery reaches")
    p.set_defaults(func=run)


def check_record_path(path: Path) -> Path:
    """Refuse, before any device is opened, a recording path that cannot be created (docs/cli.md, "Output
    paths"): an existing file (recordings are never overwritten), a folder, a parent that is missing or a
    file, a place where nothing can be written."""
    from alfs.cli.options import check_output_file
    from alfs.errors import ConfigError
    if path.is_dir():
        raise ConfigError(f"--record {path}: is a folder, expected a new file name (e.g. {path / 'session.h5'})")
    if path.exists() or path.is_symlink():
        raise ConfigError(f"--record {path}: already exists: choose another file name (a recording is never "
                          f"overwritten)")
    for parent in path.parents:
        if parent.exists() or parent.is_symlink():
            if not parent.is_dir():
                raise ConfigError(f"--record {path}: {parent} is a file, expected a folder")
            break
    if not path.parent.is_dir():
        raise ConfigError(f"--record {path}: the folder {path.parent} does not exist: create it first")
    return check_output_file(path, "--record")


def run(args, stream=None):
    from alfs.errors import ConfigError, RecorderError
    stream = stream or sys.stdout
    if args.list_streams:
        from alfs.emg.lsl_source import list_streams
        found = list_streams(2.0)
        stream.write("\n".join(str(s) for s in found) + "\n" if found else "no LSL stream visible\n")
        return 0
    if not args.session:
        raise ConfigError("--session FILE is required (a session file: see session/example.toml, docs/session.md)")
    if args.duration_s is not None and not args.duration_s > 0:
        raise ConfigError(f"--duration-s: expected a positive number of seconds, got {args.duration_s}")
    from alfs.session.devices import open_session_devices
    from alfs.session.operator import END_EXIT_CODES, run_operator
    from alfs.session.settings import SessionSettings
    from alfs.session.summary import memory_summary_lines, summary_lines
    from alfs.session.view import KeyReader, Screen
    from alfs.stim.governor import install_exit_hooks

    settings = SessionSettings.load(args.session)
    record = Path(args.record) if args.record else Path(f"session-{datetime.now():%Y%m%d-%H%M%S}.h5")
    check_record_path(record)
    install_exit_hooks()          # SIGTERM/SIGHUP/SIGQUIT end the session with its summary, also without stimulator
    screen = Screen(stream, live=False if args.plain else None)
    with open_session_devices(settings, port=args.port, stimulator=args.stimulator,
                              no_stimulation=args.no_stimulation, record_path=record, out=screen.message,
                              fault_plan=args.fault_plan, stream=stream, lsl_out=args.lsl_out,
                              session_text=Path(args.session).read_text(encoding="utf-8"),
                              allow_simulated_profile=args.allow_simulated_profile) as session:
        if args.mvc_step:
            from alfs.session.mvc import run_mvc_step
            run_mvc_step(session)
        with KeyReader() as keys, screen:
            keys.on_resume = screen.resumed
            screen.message("session started DISARMED: press a to arm, space to pause, r to re-tare, q to stop")
            summary, reason = run_operator(session, screen, keys, duration_s=args.duration_s)
    code = session.end_signal.code if session.end_signal is not None else END_EXIT_CODES.get(session.end_kind, 0)
    try:
        stream.write(f"session ended ({reason}); recording {summary.path} "
                     f"({'closed cleanly' if summary.closed_cleanly else 'NOT closed cleanly'})\n")
        try:
            lines = summary_lines(summary.path)
        except (ConfigError, OSError) as exc:    # the file cannot be read back (the recording failed)
            lines = memory_summary_lines(summary) + [f"  (the recording cannot be summarised: {exc})"]
        else:
            if summary.recorder_failed_at_s is not None:
                lines += memory_summary_lines(summary, recording_only=True)
        stream.write("\n".join(lines) + "\n")
        stream.flush()
    except OSError as exc:         # the terminal is gone (SIGHUP): the recording is closed, nothing else to do
        log.warning("summary not printed: %s", exc)
    if summary.recorder_failed_at_s is not None and code == 0:
        raise RecorderError(f"the recording {summary.path} failed {summary.recorder_failed_at_s:.1f} s into the "
                            f"session (summary above, from memory); what was flushed before is in the file")
    return code
