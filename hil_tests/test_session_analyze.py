"""`alfs analyze` on a recording the live session wrote (not one built by hand): the simulated chain of
`alfs demo` (the product firmware on the simulated Uno driven by the reference cycle, the simulated EMG
amplifier over LSL with the loopback config, the in-process simulated stimulator) records ~14 s, then
`alfs analyze session.h5` runs on the file.

Known answers from outside the analysis:

* pushes and cycle time: the simulator's schedule (`DemoResult.schedule`, the reference cycle's period);
* the model step: the simulated person's EMG envelopes follow a fixed fraction of the activations the session's
  tables require at the true phase (`alfs.session.demo.VoluntaryActivation`), and the tables and the analysis's
  model are the same model on the same reference cycle's angles with the measured (here: the reference
  cycle's) forces. So EMA (model) and MMA (EMG) must agree in shape: r > 0.8 for the muscles the tables drive
  clearly (peak required activation above 0.1; the EMG of an almost silent muscle is baseline noise);
* the EMG's level: the simulated amplifier's rms is set so that the envelope at activation 1 is the profile's
  MVC level, and the analysis normalises by the recorded profile's MVC levels (the session stores the profile
  as JSON): the mean over the cycle of MMA is the voluntary fraction times the mean required activation (the
  low-pass keeps the mean), within 12 % for muscles with a mean required activation above 0.03 (the band-pass
  drops ~1 % of the spectrum; the amplifier's 2 µV baseline noise counts more the quieter the muscle).
"""
import contextlib
import io
import json

import numpy as np
import pytest

from alfs.cli import main as alfs_main
from alfs.model.parameters import MUSCLE_NAMES

RELAXED = {("force", "stale_ms"): 300.0, ("stimulation", "watchdog_ms"): 250.0, ("emg", "stale_ms"): 500.0}
DURATION_S = 14.0
#: Peak required activation below which a muscle's EMG is mostly the amplifier's noise floor (not compared).
ACTIVE_PEAK = 0.1
MIN_R_ACTIVE = 0.8
VOLUNTARY_FRACTION = 0.4
ACTIVE_MEAN = 0.03
LEVEL_REL = 0.12


def _rearm(session, elapsed_s):
    """A loaded machine can stall the simulated board's pty past the stale-force limit: re-arm after it."""
    if session.state == "fault":
        session.arm("test: re-arm after a timing fault")


@pytest.fixture(scope="module")
def demo(tmp_path_factory, product_elf):
    from alfs.session.demo import run_demo
    return run_demo(DURATION_S, tmp_path_factory.mktemp("demo"), plain=True, report=False, stream=io.StringIO(),
                    progress=False, changes=RELAXED, during=_rearm, stimulator="sim", fusion="full",
                    voluntary_fraction=VOLUNTARY_FRACTION)


@pytest.fixture(scope="module")
def analysed(demo, tmp_path_factory):
    out = tmp_path_factory.mktemp("analysis") / "out"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = alfs_main(["analyze", str(demo.paths["recording"]), "-o", str(out)])
    assert rc == 0, buf.getvalue()
    return json.loads((out / "summary.json").read_text()), buf.getvalue(), out


def test_pushes_and_cycle_time_are_the_simulators(analysed, demo):
    s, _, _ = analysed
    period = demo.control.period_s
    assert s["kind"] == "alfs" and s["n_cycles_found"] >= 5
    # demo_schedule varies each cycle around the reference period by 3 % (sd, seeded): the mean of the kept
    # cycles within 2 % of the period
    assert s["cycle_time_s"]["mean"] == pytest.approx(period, rel=0.02)


def test_the_model_step_runs_on_the_reference_angles_and_gives_ema_mma(analysed, demo):
    s, printed, out = analysed
    assert "reference cycle" in s["estimate"]["joint_angles"] and "no joint kinematics" in s["estimate"]["joint_angles"]
    assert s["estimate"]["reference_cycle"] == demo.control.cycle.provenance
    assert set(s["ema_vs_mma"]) == set(MUSCLE_NAMES) and "EMA-MMA" in s["correlations"]
    assert "reference cycle" in printed and all(f"EMA-MMA {m}:" in printed for m in MUSCLE_NAMES)
    header = (out / "curves.csv").read_text().splitlines()[0].split(",")
    assert all(f"ema_{m}" in header for m in MUSCLE_NAMES)
    peak_required = np.asarray(demo.control.tables.activation).max(axis=0)
    active = [m for j, m in enumerate(MUSCLE_NAMES) if peak_required[j] > ACTIVE_PEAK]
    assert len(active) >= 3
    for m in active:
        v = s["ema_vs_mma"][m]
        assert v["r"] is not None and v["r"] > MIN_R_ACTIVE, (m, v)


def test_the_emg_is_normalised_by_the_recorded_profiles_mvc_levels(analysed, demo):
    s, _, out = analysed
    assert s["emg"]["normalisation"] == "MVC levels of the recorded profile"
    lines = (out / "curves.csv").read_text().splitlines()
    header = lines[0].split(",")
    curves = np.array([ln.split(",") for ln in lines[1:]], float)
    required = np.asarray(demo.control.tables.activation)
    checked = 0
    for j, m in enumerate(MUSCLE_NAMES):
        if required[:, j].mean() <= ACTIVE_MEAN:
            continue
        mma_mean = curves[:-1, header.index(f"emg_{m}_mean")].mean()      # 0..99 %: 100 % is 0 % again
        assert mma_mean == pytest.approx(VOLUNTARY_FRACTION * required[:, j].mean(), rel=LEVEL_REL), m
        checked += 1
    assert checked >= 3
