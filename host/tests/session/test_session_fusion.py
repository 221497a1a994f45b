"""Fusion: hand-calculated targets for each mode, gate and EMG policy."""
import math

import pytest

from alfs.session.fusion import fuse

M = ("AD", "PD", "PM")
NAN = math.nan


def f(required, voluntary, bad=("", "", ""), **kw):
    args = dict(fusion="assist_as_needed", assist_gain=1.0, policy="fault", confidence=1.0, min_confidence=0.5,
                muscles=M)
    args.update(kw)
    return fuse(required, voluntary, bad, **args)


def test_assist_as_needed_stimulates_the_deficit():
    r = f((0.6, 0.2, 0.5), (0.25, 0.3, 0.0), assist_gain=0.8)
    assert r.target == pytest.approx((0.8 * 0.35, 0.0, 0.4))     # PD: more voluntary than required -> 0
    assert r.gated == "" and r.fault == ""


def test_full_ignores_emg_even_when_bad():
    r = f((0.6, 0.2, 1.4), (NAN, NAN, NAN), bad=("stale", "stale", "stale"), fusion="full")
    assert r.target == (0.6, 0.2, 1.0) and r.fault == ""


def test_low_confidence_gates_everything():
    r = f((0.6, 0.2, 0.5), (0, 0, 0), confidence=0.49)
    assert r.target == (0.0, 0.0, 0.0) and r.gated == "phase_confidence_low"


def test_no_phase_gives_zero():
    r = f((NAN,) * 3, (0, 0, 0))
    assert r.target == (0.0, 0.0, 0.0) and r.gated == "no_phase"


def test_policy_fault_on_bad_emg():
    r = f((0.6, 0.2, 0.5), (0.1, 0.1, 0.1), bad=("", "flat", ""))
    assert r.target == (0.0, 0.0, 0.0) and "PD (flat)" in r.fault and r.fault_kind == "emg_flat"
    r = f((0.6, 0.2, 0.5), (0.1, 0.1, 0.1), bad=("stale", "stale", "stale"))
    assert r.target == (0.0, 0.0, 0.0) and r.fault_kind == "stale_emg"
    r = f((0.6, 0.2, 0.5), (0.1, 0.1, 0.1), bad=("", "flat", "stale"))     # the stream is stale: that first
    assert r.fault_kind == "stale_emg"


def test_policy_zero_and_required_affect_only_the_bad_muscle():
    z = f((0.6, 0.2, 0.5), (0.1, 0.1, 0.1), bad=("", "flat", ""), policy="zero")
    assert z.target == pytest.approx((0.5, 0.0, 0.4)) and z.fault == ""
    q = f((0.6, 0.2, 0.5), (0.1, 0.1, 0.1), bad=("", "flat", ""), policy="required")
    assert q.target == pytest.approx((0.5, 0.2, 0.4))


def test_not_ready_emg_is_zero_without_a_fault():
    r = f((0.6, 0.2, 0.5), (0.1, 0.1, 0.1), bad=("not_ready", "", ""))
    assert r.target == pytest.approx((0.0, 0.1, 0.4)) and r.fault == ""
