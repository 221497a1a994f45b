"""`alfs sim-emg`: run the simulated EMG amplifier (an LSL outlet, machine scope) until Ctrl-C."""
import logging
import os
import signal
import sys
import tempfile
import threading
from pathlib import Path

from alfs.cli.options import non_negative_int, positive_float
from alfs.errors import ConfigError

log = logging.getLogger(__name__)


def register(subparsers):
    p = subparsers.add_parser(
        "sim-emg", help="run the simulated EMG amplifier (6 ch x 2 kHz over LSL, machine scope)",
        description="Publish simulated surface EMG as an LSL stream (docs/emg.md): per channel, Gaussian noise with "
                    "the Shwedyk spectrum whose amplitude follows an activation, plus baseline noise. LSL stays "
                    "on this machine: LSLAPICFG must name a machine-scope config (default: the repository's "
                    "hil_tests/lsl_loopback.cfg). A control socket (mode 0600) takes fault commands: status, "
                    "stop, start, flat CH 0|1, clock_jump S, impostor 0|1 [other], recreate, activation V[,V...], "
                    "quit.")
    p.add_argument("--name", default=None, help="LSL stream name (default ALFS-EMG-sim)")
    p.add_argument("--source-id", default=None, help="LSL source id (default alfs-sim-emg-1)")
    p.add_argument("--channels", default=None, help="comma-separated channel labels (default AD,PD,PM,LBB,LOTB,LATB)")
    p.add_argument("--rate-hz", type=positive_float, default=2000.0, help="sampling rate (default 2000)")
    p.add_argument("--activation", default="0.2",
                   help="voluntary activation 0-1, one value or one per channel (default 0.2)")
    p.add_argument("--mvc-rms-uv", type=positive_float, default=300.0,
                   help="rms at full activation, µV (default 300)")
    p.add_argument("--seed", type=non_negative_int, default=1, help="noise seed (default 1)")
    p.add_argument("--control", default=None, metavar="PATH",
                   help="control socket path (default: a private temporary directory; printed)")
    p.add_argument("--duration-s", type=positive_float, default=None, help="stop after this long")
    p.set_defaults(func=run)


def _activation(text, n):
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(f"--activation: expected numbers 0-1 separated by commas, got {text!r}") from None
    if len(values) not in (1, n) or any(not 0 <= v <= 1 for v in values):
        raise ConfigError(f"--activation: expected 1 or {n} values in 0-1, got {text!r}")
    return values


def run(args) -> int:
    if not os.environ.get("LSLAPICFG"):
        from alfs.sim.emg_amplifier import REPO_LSL_CONFIG

        if REPO_LSL_CONFIG.is_file():
            os.environ["LSLAPICFG"] = str(REPO_LSL_CONFIG)
            log.info("LSLAPICFG not set: using %s (machine scope)", REPO_LSL_CONFIG)
    from alfs.sim.emg_amplifier import (DEFAULT_CHANNELS, DEFAULT_NAME, DEFAULT_SOURCE_ID, ControlServer,
                                        EmgSignalModel, SimulatedEmgAmplifier)

    # given but empty ("") is a mistake, not "the default" (review 35525ed finding 23)
    channels = tuple(c.strip() for c in args.channels.split(",")) if args.channels is not None else DEFAULT_CHANNELS
    if not all(channels) or len(set(channels)) != len(channels):
        raise ConfigError(f"--channels: expected distinct non-empty comma-separated labels such as "
                          f"{','.join(DEFAULT_CHANNELS)}, got {args.channels!r}")
    for flag, value in (("--name", args.name), ("--source-id", args.source_id)):
        if value is not None and not value.strip():
            raise ConfigError(f"{flag}: expected a non-empty LSL {flag[2:].replace('-', ' ')}, got {value!r}")
    model = EmgSignalModel(rate_hz=args.rate_hz, mvc_rms_v=args.mvc_rms_uv * 1e-6, seed=args.seed)
    amp = SimulatedEmgAmplifier(_activation(args.activation, len(channels)), name=args.name or DEFAULT_NAME,
                                source_id=args.source_id or DEFAULT_SOURCE_ID, channels=channels, model=model)
    tmp = None
    if args.control:
        control = Path(args.control)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="alfs-sim-emg-")
        control = Path(tmp.name) / "control.sock"
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    server = None
    try:
        with amp:
            server = ControlServer(amp, control).start()
            print(f"SIM-EMG READY name={amp.name} source_id={amp.source_id} channels={','.join(channels)} "
                  f"rate_hz={model.rate_hz:g} control={control}", flush=True)
            waited = 0.0
            try:
                while not stop.wait(0.2) and not server.quit.is_set():
                    waited += 0.2
                    if args.duration_s is not None and waited >= args.duration_s:
                        break
            except KeyboardInterrupt:
                pass
            log.info("simulated EMG: %d samples published", amp.samples_sent)
    finally:
        if server is not None:
            server.close()
        signal.signal(signal.SIGTERM, previous)
        if tmp is not None:
            tmp.cleanup()
    print(f"SIM-EMG DONE samples={amp.samples_sent}", file=sys.stdout, flush=True)
    return 0
