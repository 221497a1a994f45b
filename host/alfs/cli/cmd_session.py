"""`alfs session`: the live FES session on real devices (or acquisition only with --no-stimulation).

The session file (docs/session.md) names the sensor's calibration, the person's stimulation profile, the EMG
stream and the stimulator; the command-line options override the port, the stimulator and the recording.
The session starts DISARMED (everything runs and is recorded, stimulation is zero); press `a` to arm, space
to pause (zero) and resume, `q` or Ctrl-C to stop (zero first, then the recording is closed).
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
    p.add_argument("--lsl-out", action="store_true",
                   help="also publish forces, phase and governed intensities as LSL outlets (for LabRecorder); "
                        "off by default: they are visible to every machine LSL discovery reaches")
    p.set_defaults(func=run)


def run(args, stream=None):
    from alfs.errors import ConfigError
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
    from alfs.session.operator import run_operator
    from alfs.session.settings import SessionSettings
    from alfs.session.summary import summary_lines
    from alfs.session.view import KeyReader, Screen

    settings = SessionSettings.load(args.session)
    record = Path(args.record) if args.record else Path(f"session-{datetime.now():%Y%m%d-%H%M%S}.h5")
    screen = Screen(stream, live=False if args.plain else None)
    with open_session_devices(settings, port=args.port, stimulator=args.stimulator,
                              no_stimulation=args.no_stimulation, record_path=record, out=screen.message,
                              fault_plan=args.fault_plan, stream=stream, lsl_out=args.lsl_out,
                              session_text=Path(args.session).read_text(encoding="utf-8")) as session:
        if args.mvc_step:
            from alfs.session.mvc import run_mvc_step
            run_mvc_step(session)
        with KeyReader() as keys, screen:
            screen.message("session started DISARMED: press a to arm, space to pause, q to stop")
            summary, reason = run_operator(session, screen, keys, duration_s=args.duration_s)
    stream.write(f"session ended ({reason}); recording {summary.path} "
                 f"({'closed cleanly' if summary.closed_cleanly else 'NOT closed cleanly'})\n")
    stream.write("\n".join(summary_lines(summary.path)) + "\n")
    return 0
