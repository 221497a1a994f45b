"""`alfs stim-check` run as a program with its keys from a file, on the simulated RehaStim2 (and `sim`).

References: the expected thresholds are the number of step keys times the step (hand count of the key
script); what was stimulated is read from the simulated device's own log.
"""
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from alfs.sim.rehastim2 import SimulatedRehaStim2
from alfs.stim.profile import load_profile
from stim_testkit import PROFILE_CURRENT, PROFILE_PULSE_WIDTH

ALFS = [sys.executable, "-c", "import sys; from alfs.cli import main; sys.exit(main())"]


def stim_check(profile, spec, keys, *extra, timeout=60):
    keys_path = Path(profile).with_name("keys.txt")
    keys_path.write_text(keys)
    return subprocess.run([*ALFS, "stim-check", "--profile", str(profile), "--stimulator", spec, "--keys",
                           str(keys_path), "--watchdog-ms", "250", "--operator", "test clinician", *extra],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def person(tmp_path):
    path = tmp_path / "person.toml"
    shutil.copy(PROFILE_CURRENT, path)
    return path


@pytest.fixture
def device():
    with SimulatedRehaStim2() as dev:
        yield dev


def channel_currents(device, ch):
    return [e["channels"][str(ch)][0] for e in device.events("output") if str(ch) in e["channels"]]


def test_two_channels_on_the_simulated_rehastim2(person, device):
    keys = "+" * 12 + "t" + "+" * 9 + "m" + "\n" + " " * 20 + "t" + "+" * 5 + "m\n"
    r = stim_check(person, f"rehastim2:{device.port}:ack_ms=1000", keys, "--channels", "4,1")
    assert r.returncode == 0, r.stdout + r.stderr
    new = load_profile(person)
    assert new.version == 2
    assert (new.channel(4).threshold_ma, new.channel(4).max_comfortable_ma) == (12.0, 21.0)
    assert (new.channel(1).threshold_ma, new.channel(1).max_comfortable_ma) == (20.0, 25.0)
    assert new.channel(2) == load_profile(PROFILE_CURRENT).channel(2)        # untouched
    old = load_profile(person.with_name("person.v1.toml"))
    assert old.version == 1 and old.channel(4).threshold_ma == 14.0
    assert "stim-check by test clinician" in new.history[-1].change and "channel 4 threshold 14->12 mA" in \
        new.history[-1].change
    # the device saw a staircase of 1 mA steps on channel 4 up to 21 mA, then on channel 1 up to 25 mA
    c4 = [c for c in channel_currents(device, 4) if c > 0]
    assert c4 == sorted(c4) and max(c4) == 21 and set(range(1, 22)) <= set(c4)
    assert max(channel_currents(device, 1)) == 25
    for e in device.events("output"):          # one channel at a time
        assert sum(1 for v in e["channels"].values() if v[0] > 0) <= 1
    assert not device.events("output")[-1]["stimulating"]
    assert "profile written" in r.stdout and "person.v1.toml" in r.stdout


def test_any_other_key_stops_at_once_and_keeps_completed_channels(person, device):
    keys = "+" * 15 + "t" + "+" * 3 + "m" + "+" * 8 + "x" + "+" * 30
    r = stim_check(person, f"rehastim2:{device.port}:ack_ms=1000", keys, "--channels", "5,6")
    assert r.returncode == 3
    assert "STIMULATION STOPPED" in r.stdout and "key 'x' on channel 6" in r.stdout
    assert max(channel_currents(device, 6)) == 8           # nothing after the x
    new = load_profile(person)
    assert (new.channel(5).threshold_ma, new.channel(5).max_comfortable_ma) == (15.0, 18.0)
    assert new.channel(6) == load_profile(PROFILE_CURRENT).channel(6)
    stop = device.events("stop_channel_list")[-1]
    nonzero_after = [e for e in device.events("output") if e["t_s"] > stop["t_s"] and e["stimulating"]]
    assert not nonzero_after


def test_end_of_keys_stops_and_writes_nothing(person, device):
    r = stim_check(person, f"rehastim2:{device.port}:ack_ms=1000", "+" * 5, "--channels", "2")
    assert r.returncode == 3 and "the end of the key input" in r.stdout
    assert "unchanged" in r.stdout and load_profile(person).version == 1
    assert not person.with_name("person.v1.toml").exists()
    assert not device.events("output")[-1]["stimulating"]


def test_device_fault_stops_the_procedure(person, device):
    proc = subprocess.Popen([*ALFS, "stim-check", "--profile", str(person), "--stimulator",
                             f"rehastim2:{device.port}:ack_ms=1000", "--keys", "-", "--watchdog-ms", "250", "--channels", "3"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdin.write("+" * 10)
    proc.stdin.flush()
    device.wait_for(lambda ev: [e for e in ev if e["ev"] == "output" and e["channels"].get("3", [0])[0] >= 10],
                    timeout_s=20)
    device.command("stim-error -2")
    proc.wait(30)                        # stdin stays open: the end of the keys must not be what stops it
    out, err = proc.stdout.read(), proc.stderr.read()
    proc.stdin.close()
    assert proc.returncode == 3
    assert "STIMULATION STOPPED" in out and "electrode error" in out
    assert load_profile(person).version == 1


def test_search_ceiling_and_charge_ceiling_hold(person):
    # channel 3 (PM) has a 13.5 uC charge ceiling at 300 us: 45 mA; the search ceiling 50 + 10 is cut to 45
    r = stim_check(person, "sim", "+" * 60 + "q", "--channels", "3")
    assert r.returncode == 3
    assert "search ceiling 45 mA" in r.stdout and "at the search ceiling (45 mA)" in r.stdout


def test_pulse_width_modulation_steps_the_width(tmp_path):
    path = tmp_path / "pw.toml"
    shutil.copy(PROFILE_PULSE_WIDTH, path)
    # the first step goes to the device's shortest pulse (20 us), then 10 us per key: 20, 30, ..., 100 | 220
    r = stim_check(path, "sim", "+" * 9 + "t" + "+" * 12 + "m", "--channels", "5", "--step-us", "10")
    assert r.returncode == 0, r.stdout + r.stderr
    new = load_profile(path)
    assert (new.channel(5).threshold_us, new.channel(5).max_comfortable_us) == (100.0, 220.0)
    assert new.channel(5).current_ma == 35.0


@pytest.mark.parametrize("args, message", [
    (["--channels", "7"], "channel 7 is not in the profile"),
    (["--step-ma", "0.5"], "expected a positive multiple of the simulated stimulator's resolution (1 mA)"),
    (["--watchdog-ms", "400"], "argument --watchdog-ms"),
    (["--step-ma", "nan"], "argument --step-ma"),
    (["--step-ma", "25"], "argument --step-ma"),          # review 35525ed finding 10: at most 5 mA per key
    (["--step-us", "200"], "argument --step-us"),         # at most 50 us per key
    (["--ceiling", "3", "--step-ma", "5"], "--ceiling 3 mA (channel 1: 3 mA within the device and charge limits): "
                                           "must be above one step (--step-ma 5)"),
])
def test_bad_arguments_are_one_line_errors(person, args, message):
    r = subprocess.run([*ALFS, "stim-check", "--profile", str(person), "--stimulator", "sim", "--keys", "/dev/null",
                        *args], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]          # argparse prints its usage above the one error line
    assert last.startswith("alfs stim-check: error: ") and message in last


def test_missing_profile_names_the_file(tmp_path):
    r = subprocess.run([*ALFS, "stim-check", "--profile", str(tmp_path / "nobody.toml"), "--stimulator", "sim"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "nobody.toml: cannot read the stimulation profile" in r.stderr


def test_a_measurement_on_the_simulated_canopen_node(person, tmp_path):
    """The same procedure on the CANopen node process behind its simulated slcan adapter (as a CANable): the
    thresholds are the hand count of the keys, and the node's own log shows the staircase it pulsed."""
    from alfs.sim.canopen_node import NodeProcess
    with NodeProcess(5, tmp_path) as proc:
        t_start = time.monotonic()
        keys = "+" * 12 + "t" + "+" * 9 + "m\n"
        r = stim_check(person, f"canopen:slcan:{proc.port}:node=5:settle_s=0", keys, "--channels", "4",
                       timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
        pulsed = [e["pulsed_ma"] for e in proc.events() if e["ev"] == "sync" and e["t"] > t_start]
        outputs = [e["currents_ma"] for e in proc.events() if e["ev"] == "output" and e["t"] > t_start]
    new = load_profile(person)
    assert new.version == 2
    assert (new.channel(4).threshold_ma, new.channel(4).max_comfortable_ma) == (12.0, 21.0)
    c4 = [p[3] for p in pulsed if p[3] > 0]
    assert c4 == sorted(c4) and max(c4) == 21 and set(range(1, 22)) <= {round(c) for c in c4}
    assert all(sum(1 for v in p if v > 0) <= 1 for p in pulsed)       # one channel at a time
    assert outputs and not any(outputs[-1])                             # the node's output ended at zero
