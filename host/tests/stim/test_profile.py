"""Profile validation: every refused case of issue 9 (and the others the format refuses) with its message.

The reference for the device limits is the ScienceMode2 description (RehaStim2: 0-130 mA, 20-500 µs,
8 channels), which is also what pysciencemode's `Channel.check_value_param` enforces; the test builds
the RehaStim2 limits from pysciencemode's own checks so that a drift between the two is caught.
"""
import copy
import re
import tomllib
from pathlib import Path

import pytest

from alfs.errors import ConfigError
from alfs.stim.profile import dumps_profile, load_profile, parse_profile, save_new_version
from alfs.stim.stimulator import DeviceLimits

REPO = Path(__file__).resolve().parents[3]
PROFILES = REPO / "profiles"

REHASTIM2 = DeviceLimits(name="RehaStim2", n_channels=8, current_ma=(0.0, 130.0), pulse_width_us=(20.0, 500.0),
                         frequency_hz=(1.0, 50.0))


def base() -> dict:
    return {
        "format": "alfs-stim-profile", "format_version": 1, "person": "T-01", "version": 1,
        "stimulation": {"modulation": "current", "frequency_hz": 40.0, "ramp_s": 1.0, "slew_ma_per_s": 200.0},
        "channel": [
            {"channel": 1, "muscle": "AD", "threshold_ma": 15.0, "max_comfortable_ma": 40.0, "pulse_width_us": 300},
            {"channel": 2, "muscle": "PD", "threshold_ma": 18, "max_comfortable_ma": 45, "pulse_width_us": 250},
        ],
    }


def refused(d: dict, pattern: str, limits=REHASTIM2) -> str:
    with pytest.raises(ConfigError) as ei:
        p = parse_profile(d, "person.toml")
        if limits is not None:
            p.check_device(limits)
    msg = str(ei.value)
    assert msg.startswith("person.toml: "), msg
    assert re.search(pattern, msg), msg
    return msg


def test_base_profile_is_valid():
    p = parse_profile(base(), "person.toml")
    p.check_device(REHASTIM2)
    assert p.channel_numbers == (1, 2)
    assert p.channel(2).pulse_width_us == 250.0
    assert p.dead_band == 0.02


def test_rehastim2_limits_match_pysciencemode():
    """pysciencemode's Channel accepts exactly 0-130 mA, 0-500 us, channels 1-8 for the RehaStim2."""
    from pysciencemode import Channel, Device, Modes
    for amp, ok in ((130, True), (131, False), (0, True), (-1, False)):
        if ok:
            Channel(mode=Modes.SINGLE, no_channel=1, amplitude=amp, pulse_width=300, device_type=Device.Rehastim2)
        else:
            with pytest.raises(ValueError):
                Channel(mode=Modes.SINGLE, no_channel=1, amplitude=amp, pulse_width=300,
                        device_type=Device.Rehastim2)
    for ch, ok in ((8, True), (9, False), (0, False)):
        if ok:
            Channel(mode=Modes.SINGLE, no_channel=ch, amplitude=1, pulse_width=300, device_type=Device.Rehastim2)
        else:
            with pytest.raises(ValueError):
                Channel(mode=Modes.SINGLE, no_channel=ch, amplitude=1, pulse_width=300, device_type=Device.Rehastim2)
    with pytest.raises(ValueError):
        Channel(mode=Modes.SINGLE, no_channel=1, amplitude=1, pulse_width=501, device_type=Device.Rehastim2)
    from alfs.stim.rehastim2 import REHASTIM2_LIMITS
    assert REHASTIM2_LIMITS.current_ma == (0.0, 130.0)
    assert REHASTIM2_LIMITS.pulse_width_us == (20.0, 500.0)   # the device stretches < 20 us to 20 us
    assert REHASTIM2_LIMITS.n_channels == 8


# -- the refusals the issue lists -----------------------------------------------------------------------------
def test_threshold_equal_to_maximum_refused():
    d = base()
    d["channel"][0]["threshold_ma"] = 40.0
    refused(d, r"channel 1 \(entry 1\): field 'threshold_ma': the motor threshold \(40\) must be below "
               r"max_comfortable_ma \(40\)")


def test_threshold_above_maximum_refused():
    d = base()
    d["channel"][1]["threshold_ma"] = 50
    refused(d, r"channel 2 \(entry 2\): field 'threshold_ma': the motor threshold \(50\) must be below")


def test_cap_above_device_limit_refused():
    d = base()
    d["channel"][0]["max_comfortable_ma"] = 140.0
    msg = refused(d, r"channel 1 \(entry 1\): field 'max_comfortable_ma' = 140 mA is above the RehaStim2 limit "
                     r"of 130 mA")
    assert "130" in msg


def test_pulse_width_outside_device_range_refused():
    for pw in (10, 600):
        d = base()
        d["channel"][1]["pulse_width_us"] = pw
        refused(d, rf"channel 2 \(entry 2\): field 'pulse_width_us' = {pw} us is outside the RehaStim2 range "
                   r"20-500 us")


def test_unknown_muscle_refused():
    d = base()
    d["channel"][1]["muscle"] = "BIC"
    refused(d, r"channel 2 \(entry 2\): field 'muscle': unknown muscle 'BIC', expected one of "
               r"\['AD', 'PD', 'PM', 'LBB', 'LOTB', 'LATB'\]", limits=None)


def test_duplicate_channel_refused():
    d = base()
    d["channel"][1]["channel"] = 1
    refused(d, r"duplicate channel 1 \(entries 1 and 2\)", limits=None)


def test_channel_outside_1_to_8_refused():
    for ch in (0, 9):
        d = base()
        d["channel"][0]["channel"] = ch
        refused(d, rf"\[\[channel\]\] entry 1: field 'channel': expected the stimulator channel, an integer 1-8, "
                   rf"got {ch}", limits=None)


def test_channel_beyond_a_smaller_device_refused():
    d = base()
    d["channel"][1]["channel"] = 6
    small = DeviceLimits("4-channel stimulator", 4, (0, 100), (20, 500), (1, 100))
    refused(d, r"channel 6 \(entry 2\): field 'channel' = 6: the 4-channel stimulator has channels 1-4", limits=small)


def test_frequency_outside_device_range_refused():
    d = base()
    d["stimulation"]["frequency_hz"] = 80.0
    refused(d, r"field 'stimulation.frequency_hz' = 80 Hz is outside the RehaStim2 range 1-50 Hz")


# -- other refusals ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value, pattern", [
    ("20", r"expected a number of mA, got '20'"),
    (True, r"expected a number of mA, got True"),
    (float("nan"), r"expected a finite number of mA, got nan"),
    (float("inf"), r"expected a finite number of mA, got inf"),
    (-5.0, r"expected > 0 mA, got -5"),
    (0, r"expected > 0 mA, got 0"),
])
def test_bad_numbers_refused(value, pattern):
    d = base()
    d["channel"][0]["threshold_ma"] = value
    refused(d, r"channel 1 \(entry 1\): field 'threshold_ma': " + pattern, limits=None)


def test_missing_field_refused():
    d = base()
    del d["channel"][0]["max_comfortable_ma"]
    refused(d, r"channel 1 \(entry 1\): field 'max_comfortable_ma': missing \(expected a number of mA\)", limits=None)


def test_misspelt_optional_field_refused_not_ignored():
    d = base()
    d["channel"][0]["max_charge_uC"] = 10.0
    refused(d, r"channel 1 \(entry 1\): unknown field\(s\) \['max_charge_uC'\]", limits=None)
    d = base()
    d["stimulation"]["slew_limit"] = 10
    refused(d, r"unknown field\(s\) \['stimulation.slew_limit'\]", limits=None)
    d = base()
    d["persn"] = "x"
    refused(d, r"unknown field\(s\) \['persn'\]", limits=None)


def test_field_of_the_other_modulation_refused():
    d = base()
    d["channel"][0]["threshold_us"] = 100
    refused(d, r"channel 1 \(entry 1\): field 'threshold_us': does not apply with modulation = 'current'", limits=None)


def test_unknown_modulation_refused():
    d = base()
    d["stimulation"]["modulation"] = "amplitude"
    refused(d, r"field 'stimulation.modulation': expected one of \['current', 'pulse_width'\], got 'amplitude'",
            limits=None)


def test_charge_ceiling_below_threshold_refused():
    d = base()
    d["channel"][0]["max_charge_uc"] = 4.0   # threshold 15 mA x 300 us = 4.5 uC
    refused(d, r"channel 1 \(entry 1\): field 'max_charge_uc': 4 uC is below the charge at the motor threshold "
               r"\(4.5 uC\)", limits=None)


def test_duplicate_muscle_refused():
    d = base()
    d["channel"][1]["muscle"] = "AD"
    refused(d, r"muscle 'AD' is on channels 1 and 2: one channel per muscle", limits=None)


def test_no_channels_refused():
    d = base()
    d["channel"] = []
    refused(d, r"no \[\[channel\]\] entries", limits=None)


def test_wrong_format_refused():
    d = base()
    d["format"] = "calibration"
    refused(d, r"not a stimulation profile: field 'format' is 'calibration'", limits=None)
    d = base()
    d["format_version"] = 2
    refused(d, r"field 'format_version' = 2: this alfs reads profile format version\(s\) \[1\]", limits=None)


def test_slew_of_the_modulation_required():
    d = base()
    del d["stimulation"]["slew_ma_per_s"]
    refused(d, r"field 'stimulation.slew_ma_per_s': missing", limits=None)


def test_dead_band_range():
    d = base()
    d["stimulation"]["dead_band"] = 0.5
    refused(d, r"field 'stimulation.dead_band': expected < 0.2", limits=None)


def test_pulse_width_modulation_fields():
    d = base()
    d["stimulation"] = {"modulation": "pulse_width", "frequency_hz": 30, "ramp_s": 0, "slew_us_per_s": 1000}
    d["channel"] = [{"channel": 3, "muscle": "PM", "current_ma": 40, "threshold_us": 80, "max_comfortable_us": 250}]
    p = parse_profile(d, "person.toml")
    p.check_device(REHASTIM2)
    assert p.channel(3).range_("pulse_width") == (80.0, 250.0)
    assert p.slew_per_s == 1000.0
    d["channel"][0]["threshold_us"] = 10
    refused(d, r"channel 3 \(entry 1\): field 'threshold_us' = 10 us is outside the RehaStim2 range 20-500 us")
    d["channel"][0]["threshold_us"] = 80
    d["channel"][0]["current_ma"] = 131
    refused(d, r"channel 3 \(entry 1\): field 'current_ma' = 131 mA is above the RehaStim2 limit of 130 mA")
    d["channel"][0]["current_ma"] = 40
    d["channel"][0]["pulse_width_us"] = 300
    refused(d, r"field 'pulse_width_us': does not apply with modulation = 'pulse_width'", limits=None)


def test_emg_section():
    d = base()
    d["emg"] = {"units": "mV", "channel": [{"channel": 2, "muscle": "AD", "mvc": 0.4},
                                           {"channel": 1, "muscle": "PD"}]}
    p = parse_profile(d, "person.toml")
    assert [c.channel for c in p.emg.channels] == [1, 2]
    assert p.emg.channel_of("AD") == 2 and p.emg.mvc() == {"AD": 0.4}
    bad = copy.deepcopy(d)
    bad["emg"]["channel"][1]["channel"] = 2
    refused(bad, r"EMG channel 2 appears twice", limits=None)
    bad = copy.deepcopy(d)
    bad["emg"]["channel"][1]["muscle"] = "AD"
    refused(bad, r"muscle 'AD' is recorded by two EMG channels", limits=None)
    bad = copy.deepcopy(d)
    del bad["emg"]["units"]
    refused(bad, r"field 'emg.units': missing \(MVC levels are given", limits=None)
    bad = copy.deepcopy(d)
    bad["emg"]["channel"][0]["muscle"] = "XX"
    refused(bad, r"\[\[emg.channel\]\] entry 1: field 'muscle': unknown muscle 'XX'", limits=None)
    bad = copy.deepcopy(d)
    bad["emg"]["channel"][0]["mvc"] = -1
    refused(bad, r"field 'mvc': expected > 0 mV, got -1", limits=None)


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match=r"missing.toml: cannot read the stimulation profile"):
        load_profile(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("person = \n")
    with pytest.raises(ConfigError, match=r"bad.toml: the stimulation profile is not valid TOML"):
        load_profile(bad)


# -- the shipped examples, writing and versions ---------------------------------------------------------------------
@pytest.mark.parametrize("name", ["sim_participant.toml", "sim_participant_pulse_width.toml"])
def test_shipped_profiles_are_valid_and_marked_simulated(name):
    from alfs.stim.rehastim2 import REHASTIM2_LIMITS
    p = load_profile(PROFILES / name, REHASTIM2_LIMITS)
    assert p.simulated and "not a real person" in p.notes.lower()
    assert "NOT A REAL PERSON" in (PROFILES / name).read_text()


def test_round_trip_through_the_writer():
    p = load_profile(PROFILES / "sim_participant.toml")
    again = parse_profile(tomllib.loads(dumps_profile(p)), "again")
    assert again.to_dict() == p.to_dict()


def test_save_new_version_keeps_the_old_one(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text((PROFILES / "sim_participant.toml").read_text())
    original = path.read_bytes()
    p = load_profile(path)
    changed = p.with_channel(4, threshold_ma=15.0, max_comfortable_ma=36.0)
    saved = save_new_version(changed, path, "stim-check: channel 4 threshold 15 mA, max comfortable 36 mA",
                             utc="2025-01-01T00:00:00Z")
    assert saved.archived == tmp_path / "p.v1.toml"
    assert saved.archived.read_bytes() == original
    new = load_profile(path)
    assert new.version == 2 and new.channel(4).threshold_ma == 15.0 and new.channel(4).max_comfortable_ma == 36.0
    assert new.history[-1].version == 2 and "channel 4" in new.history[-1].change
    # saving again from the stale object (loaded as version 1) is refused: the disk has version 2
    with pytest.raises(ConfigError, match=r"the file on disk is version 2, these changes were made to version 1"):
        save_new_version(changed, path, "again")
    third = save_new_version(new.with_channel(1, threshold_ma=19.0), path, "ch1")
    assert third.archived == tmp_path / "p.v2.toml" and load_profile(path).version == 3
    assert load_profile(tmp_path / "p.v2.toml").channel(4).threshold_ma == 15.0


def test_save_refuses_to_overwrite_a_different_archive(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text((PROFILES / "sim_participant.toml").read_text())
    (tmp_path / "p.v1.toml").write_text("something else")
    p = load_profile(path)
    with pytest.raises(ConfigError, match=r"p.v1.toml: an archived version 1 already exists and differs"):
        save_new_version(p, path, "x")
    assert load_profile(path).version == 1


@pytest.mark.parametrize("field, value, modulation", [("slew_ma_per_s", 1e9, "current"),
                                                       ("slew_ma_per_s", 2500, "current"),
                                                       ("slew_us_per_s", 8001, "pulse_width")])
def test_slew_limit_has_an_upper_bound(field, value, modulation):
    """Review 35525ed finding 10: a typo (2500 for 250) or 1e9 turned the slew limit off in effect."""
    d = base()
    if modulation == "pulse_width":
        d["stimulation"] = {"modulation": "pulse_width", "frequency_hz": 30, "ramp_s": 0, "slew_us_per_s": 1000}
        d["channel"] = [{"channel": 3, "muscle": "PM", "current_ma": 40, "threshold_us": 80,
                         "max_comfortable_us": 250}]
    d["stimulation"][field] = value
    limit = "1000" if modulation == "current" else "8000"
    refused(d, rf"field 'stimulation.{field}'.*expected <= {limit}", limits=None)
    d["stimulation"][field] = float(limit)
    parse_profile(d, "person.toml")                       # the bound itself is allowed
