"""`alfs replay SESSION.h5`: the recorded raw inputs through the same pipeline, offline.

With the recorded settings it reproduces the recorded decisions exactly (and says so); with other settings
(--fusion, --lead-ms, --assist-gain, --set section.key=value) it shows what would have changed, per muscle
and channel. Researchers tune the controller this way without a participant (docs/session.md, "Replay").
"""
import sys

from alfs.cli.options import non_negative_float


def register(subparsers):
    p = subparsers.add_parser("replay", help="run a session recording through the pipeline again, with other "
                                             "settings if asked", description=__doc__.splitlines()[0])
    p.add_argument("recording", metavar="SESSION.h5")
    p.add_argument("--fusion", choices=("assist_as_needed", "full"), default=None)
    p.add_argument("--lead-ms", type=non_negative_float, default=None)
    p.add_argument("--assist-gain", type=non_negative_float, default=None)
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="any session-file setting, e.g. --set phase.min_confidence=0.7 (repeatable)")
    p.set_defaults(func=run)


def run(args, stream=None):
    from alfs.errors import RecordingFormatError
    from alfs.model.parameters import MUSCLE_NAMES
    from alfs.session.replay import changes_summary, parse_set, replay

    stream = stream or sys.stdout
    changes = parse_set(args.set)
    if args.fusion is not None:
        changes[("control", "fusion")] = args.fusion
    if args.lead_ms is not None:
        changes[("phase", "lead_ms")] = args.lead_ms
    if args.assist_gain is not None:
        changes[("control", "assist_gain")] = args.assist_gain
    res = replay(args.recording, changes or None)
    stream.write(f"replay of {args.recording}\n" + "\n".join(changes_summary(res, MUSCLE_NAMES)) + "\n")
    if not changes and not res.exact:
        raise RecordingFormatError(f"{args.recording}: replay with the recorded settings did not reproduce the "
                                   f"recorded decisions (see above): the software or the tables changed since")
    return 0
