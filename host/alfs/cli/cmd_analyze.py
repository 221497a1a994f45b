"""`alfs analyze`: the paper's offline analysis of a recording (CSV directory or C3D; a session recording .h5 with
the session's reference-cycle joint angles in the model step; pushes and cycles of other pushrim kinetics)."""
from __future__ import annotations

import json
import logging
import sys
from contextlib import contextmanager
from pathlib import Path

from alfs.cli.options import check_output_dir, non_negative_int, positive_float
from alfs.errors import ConfigError

log = logging.getLogger(__name__)


def register(subparsers):
    p = subparsers.add_parser(
        "analyze",
        help="offline analysis of a recording: processed signals, cycles, model estimate, correlations",
        description="Run the paper's offline pipeline (sections 2.5-2.8) on a recording: a directory "
                    "with recording.json (see docs/signals.md) or a .c3d file; or a session recording (.h5), "
                    "whose model step runs on the joint angles of the session's reference cycle (the recording "
                    "has no joint kinematics). Writes summary.json, curves.csv and figures like the paper's "
                    "Figs. 7, 8 and 11 (a .h5: summary.json and curves.csv).",
    )
    p.add_argument("recording", nargs="?", help="recording directory, its recording.json, or a .c3d file; or pushrim "
                                                "kinetics: a session recording (.h5), a Kinetics Toolkit .ktk.zip, a "
                                                "SmartWheel .csv (pushes and cycles, docs/recording.md)")
    p.add_argument("-o", "--out", default=None, help="output directory (default: <recording>-analysis)")
    p.add_argument("--rim-radius-m", type=positive_float, default=None, help="pushrim radius, m (required for C3D)")
    p.add_argument("--emg-reference", default=None,
                   help="CSV of the submaximal reference contraction (overrides the manifest's)")
    p.add_argument("--emg-reference-rate-hz", type=positive_float, default=None,
                   help="rate of --emg-reference when it has no time_s column")
    p.add_argument("--channel-map", default=None, help="JSON file {c3d_label: channel or null} (C3D only)")
    p.add_argument("--drop-cycles", type=non_negative_int, default=2, help="cycles dropped at the start (default 2)")
    p.add_argument("--keep-cycles", type=non_negative_int, default=10, help="cycles kept after them (default 10; 0 = all)")
    p.add_argument("--normalisation", choices=("reference", "task-peak"), default="reference",
                   help="EMG normalisation: submaximal reference contraction (paper) or task peak")
    p.add_argument("--no-model", action="store_true", help="skip the model/controller estimate (MMA only)")
    p.add_argument("--no-figures", action="store_true", help="write summary.json and curves.csv only")
    p.add_argument("--write-synthetic", metavar="DIR", default=None,
                   help="write the synthetic test recording (alfs.analysis.synthetic) to DIR and exit")
    p.add_argument("--seed", type=non_negative_int, default=1, help="seed of --write-synthetic (default 1)")
    p.set_defaults(func=run)


@contextmanager
def _progress():
    """A rich progress bar on a terminal, log lines otherwise; yields a progress(stage, done, total)."""
    if sys.stderr.isatty():
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(),
                      console=Console(stderr=True), transient=True) as bar:
            task = bar.add_task("analysis", total=1)

            def update(stage, done, total):
                bar.update(task, description=f"analysis: {stage}", completed=done, total=total)

            yield update
    else:
        def update(stage, done, total):
            log.info("analysis: %s (%d/%d)", stage, done, total)

        yield update


def run(args) -> int:
    from alfs.analysis.pipeline import AnalysisConfig, analyze
    from alfs.analysis.report import write_report

    if args.write_synthetic:
        from alfs.analysis.synthetic import SyntheticSettings, synthesize, write_recording

        check_output_dir(args.write_synthetic, "--write-synthetic")
        rec, _ = synthesize(SyntheticSettings(seed=args.seed))
        print(write_recording(rec, args.write_synthetic))
        return 0
    if not args.recording:
        raise ConfigError("give a recording (directory, recording.json or .c3d), or --write-synthetic DIR")
    src = Path(args.recording)
    out = Path(args.out) if args.out else src.with_name((src.stem if src.is_file() else src.name) + "-analysis")
    check_output_dir(out, "-o/--out" if args.out else "output folder (-o)")  # before the analysis, not after
    channel_map = None
    if args.channel_map:
        try:
            channel_map = json.loads(Path(args.channel_map).read_text(encoding="utf-8-sig"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"channel map {args.channel_map}: not a readable JSON file ({exc})") from None
        if not isinstance(channel_map, dict):
            raise ConfigError(f"channel map {args.channel_map}: expected a JSON object {{label: channel}}")
    reference = None
    if args.emg_reference:
        from alfs.analysis.csvio import read_stream

        reference = read_stream(args.emg_reference, args.emg_reference_rate_hz, "EMG reference")
    from alfs.analysis.recording import KineticsRecording, load_any  # dispatch by file type
    rec = load_any(args.recording, rim_radius_m=args.rim_radius_m, emg_reference=reference, channel_map=channel_map)
    if isinstance(rec, KineticsRecording):  # no joint angles: alfs.analysis.kinetics (model step on a session's
        from alfs.analysis.kinetics import KineticsConfig, analyze_kinetics, write_kinetics_report  # reference angles)
        src = Path(args.recording)
        out = Path(args.out) if args.out else src.with_name(src.name.split(".")[0] + "-analysis")
        cfg = KineticsConfig(drop_cycles=args.drop_cycles, keep_cycles=args.keep_cycles or None)
        result = analyze_kinetics(rec, cfg, estimator=None if args.no_model else "auto")
        print("\n".join(write_kinetics_report(result, out)[1]))
        return 0
    config = AnalysisConfig(drop_cycles=args.drop_cycles, keep_cycles=args.keep_cycles or None,
                            normalisation=args.normalisation)
    with _progress() as progress:
        result = analyze(rec, config, estimator=None if args.no_model else "auto", progress=progress)
    summary = write_report(result, out, figures=not args.no_figures)
    peaks = summary["force_peaks"]
    print(f"{len(result.cycles)} cycles analysed ({summary['n_cycles_found']} found); push "
          f"{summary['push_pct_mean']:.1f} ± {summary['push_pct_sd']:.1f} % of the cycle")
    print(f"tangential peak {peaks['tangential']['peak_n']:.1f} ({peaks['tangential']['sd_n']:.1f}) N at "
          f"{peaks['tangential']['at_push_pct']:.0f} % of the push; radial max {peaks['radial']['max_n']:.1f} "
          f"({peaks['radial']['sd_n']:.1f}) N")
    for m, v in summary.get("ema_vs_mma", {}).items():
        print(f"EMA-MMA {m}: r = {v['r']:.3f} (p = {v['p']:.2g}), {v['class']}")
    print(f"written to {out}")
    return 0
