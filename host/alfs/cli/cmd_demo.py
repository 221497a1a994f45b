"""`alfs demo`: the live FES session with every device simulated (sensor, EMG amplifier, stimulator).

The simulated ALFS (the firmware on the simulated Uno) is driven by the reference cycle's pushrim forces; the
simulated EMG amplifier publishes 6 channels at 2 kHz over LSL (machine-scope config) whose envelopes follow a
voluntary activation that is a fraction of the required one, in step with the sensor's cycle; the simulated
stimulator receives the governed commands. The session auto-arms after a countdown (nobody is stimulated),
runs for --duration-s, writes the recording and the report, and ends with what was stimulated and the
accounting of every sample and command (docs/session.md, "The demo").
"""
import logging
import sys

from alfs.cli.options import fraction, non_negative_int, positive_float

log = logging.getLogger(__name__)


def push_forces_n(push_fraction: float) -> tuple[float, float]:
    """(tangential_n, radial_n) the simulated person applies at a fraction 0..1 of the push: the default
    reference cycle's force shapes (alfs.control.literature_cycle.push_forces, after the paper's section 3.2 /
    Fig. 8: tangential single peak 39.32 N at 72.84 % of the push, radial peaks at 32.88 % and 76.51 %, the
    second 30.8 N); zero outside the push."""
    from alfs.control.literature_cycle import push_forces
    if not 0.0 < push_fraction < 1.0:
        return 0.0, 0.0
    t, r = push_forces(push_fraction)
    return float(t), float(r)


class NominalConversion:
    """Counts -> N by inverting the simulator's LoadCellModel (its known truth), for comparing a calibration
    record's forces with the simulated cells' (the demo itself converts with the calibration record)."""

    def __init__(self, model):
        self.model = model

    def counts_to_force_n(self, tangential_counts, radial_counts):
        return self.model.forces_from_counts(float(tangential_counts), float(radial_counts))


def register(subparsers):
    p = subparsers.add_parser(
        "demo", help="the live FES session with every device simulated: live view, recording, report",
        description=__doc__.splitlines()[0])
    p.add_argument("--duration-s", type=positive_float, default=20.0, help="how long the armed session runs (default 20 s)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="where to write session.h5 and the report (default out/demo/<date-time>/)")
    p.add_argument("--plain", action="store_true", help="plain periodic lines even on a terminal")
    p.add_argument("--seed", type=non_negative_int, default=1, help="simulators' noise and cadence seed")
    p.add_argument("--voluntary-fraction", type=fraction, default=0.4,
                   help="the simulated person's own activation, as a fraction of the required one (default 0.4)")
    p.add_argument("--fusion", choices=("assist_as_needed", "full"), default=None,
                   help="override the demo session file's fusion")
    p.add_argument("--no-report", action="store_true", help="skip the report (markdown + PNG)")
    p.add_argument("--calibration", default=None, metavar="FILE",
                   help="convert the simulated board's counts with this calibration record instead of the demo's")
    p.add_argument("--lsl-out", action="store_true",
                   help="also publish forces, phase and governed intensities as LSL outlets (loopback config "
                        "unless LSLAPICFG is set)")
    p.add_argument("--mvc-step", action="store_true",
                   help="start with an MVC step: the simulated person contracts each muscle maximally in turn "
                        "(amplifier activation 1), and the EMG is normalised by the levels found")
    p.set_defaults(func=run)


def run(args, stream=None):
    import os
    from pathlib import Path

    from alfs.errors import ConfigError
    from alfs.session.demo import run_demo
    from alfs.session.view import KeyReader

    stream = stream or sys.stdout
    if not 0.0 <= args.voluntary_fraction <= 1.0:
        raise ConfigError(f"--voluntary-fraction: expected 0..1, got {args.voluntary_fraction}")
    if not os.environ.get("LSLAPICFG"):
        from alfs.sim.sensor import REPO_ROOT
        os.environ["LSLAPICFG"] = str(REPO_ROOT / "hil_tests" / "lsl_loopback.cfg")   # loopback only
    with KeyReader() as keys:
        res = run_demo(args.duration_s, args.out, True if args.plain else None, args.seed,
                       args.voluntary_fraction, stream, keys, fusion=args.fusion, report=not args.no_report,
                       changes={("sensor", "calibration"): str(Path(args.calibration).resolve())}
                       if args.calibration else None, lsl_out=args.lsl_out, mvc_step=args.mvc_step)
    acc, paths = res.accounting, res.paths
    from alfs.session.summary import device_lines, summary_lines
    stream.write("\n".join(summary_lines(paths["recording"]) + device_lines(paths["recording"])) + "\n")
    stream.write("accounting (the recording against the simulators' own logs):\n" + "\n".join(acc.lines()) + "\n")
    for k in ("report_md", "report_png"):
        if k in paths:
            stream.write(f"  {k.replace('_', ' ')}: {paths[k]}\n")
    if not acc.ok:
        from alfs.errors import RecorderError
        raise RecorderError("demo: the recording does not account for everything the simulators produced "
                            "(see above)")
    from alfs.session.analysis import SessionData
    faults = SessionData.load(paths["recording"]).faults()
    if faults:
        from alfs.errors import AlfsError
        raise AlfsError(f"demo: {len(faults)} fault(s) during the demo (listed above, first: [{faults[0]['code']}]): "
                        f"not a clean run; the recording accounts for everything the simulators produced")
    stream.write("alfs demo: OK, nothing lost, no fault\n")
    return 0
