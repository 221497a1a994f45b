"""Session file: every mistake named by file, section and key; round trip through the recording's dict."""
import pytest

from alfs.errors import ConfigError
from alfs.session.settings import SessionSettings

GOOD = """
format = "alfs-session"
version = 1
[sensor]
port = "/dev/rfcomm0"
calibration = "cal.json"
[phase]
lead_ms = 60
[control]
fusion = "assist_as_needed"
assist_gain = 0.8
[emg]
stream_name = "EMG"
source_id = "amp-1234"
[stimulation]
profile = "profile.toml"
stimulator = "sim"
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_good_file_loads_with_paths_relative_to_it(tmp_path):
    s = SessionSettings.load(write(tmp_path, GOOD))
    assert s.phase.lead_ms == 60.0 and isinstance(s.phase.lead_ms, float)
    assert s.control.assist_gain == 0.8 and s.emg.source_id == "amp-1234"
    assert s.path(s.sensor.calibration) == tmp_path / "cal.json"
    assert s.phase.min_confidence == 0.5            # default


def test_round_trip_through_dict_and_toml(tmp_path):
    s = SessionSettings.load(write(tmp_path, GOOD))
    again = SessionSettings.from_dict(s.to_dict(), "rec", s.base_dir)
    assert again.to_dict() == s.to_dict()
    text = SessionSettings.load(write(tmp_path, s.to_toml(), "t.toml"))
    assert text.to_dict() == s.to_dict()


@pytest.mark.parametrize("edit, match", [
    (("lead_ms = 60", "lead_ms = 600"), r"\[phase\] lead_ms = 600.0: expected a number >= 0 and <= 300"),
    (("lead_ms = 60", 'lead_ms = "60"'), r"\[phase\] lead_ms = '60': expected a number"),
    (("lead_ms = 60", "lead_msec = 60"), r"\[phase\] unknown key\(s\) \['lead_msec'\]"),
    (('fusion = "assist_as_needed"', 'fusion = "max"'), r"\[control\] fusion = 'max': expected one of"),
    (('source_id = "amp-1234"', 'source_id = ""'), r"\[emg\] source_id = '': expected the LSL source_id"),
    (("version = 1", "version = 2"), r"session file version 2"),
    (('[stimulation]', '[stimulus]'), r"unknown section\(s\) \['stimulus'\]"),
    (('[emg]', '[emg]\nenabled = false'), r"\[emg\] enabled = False: expected true with fusion 'assist_as_needed'"),
    (('[emg]', '[emg]\npolicy = "guess"'), r"\[emg\] policy = 'guess'"),
])
def test_mistakes_name_file_section_key(tmp_path, edit, match):
    p = write(tmp_path, GOOD.replace(*edit))
    with pytest.raises(ConfigError, match=match) as exc:
        SessionSettings.load(p)
    assert str(p) in str(exc.value)


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        SessionSettings.load(write(tmp_path, "format = "))
    with pytest.raises(ConfigError, match="cannot read the session file"):
        SessionSettings.load(tmp_path / "nope.toml")


def test_full_without_emg_is_fine(tmp_path):
    s = SessionSettings.load(write(tmp_path, GOOD.replace('fusion = "assist_as_needed"', 'fusion = "full"')
                                   .replace("[emg]", "[emg]\nenabled = false")))
    assert not s.emg.enabled


def test_replace_is_checked(tmp_path):
    s = SessionSettings.load(write(tmp_path, GOOD))
    assert s.replace("phase", lead_ms=0.0).phase.lead_ms == 0.0
    with pytest.raises(ConfigError, match="lead_ms"):
        s.replace("phase", lead_ms=-1.0)


@pytest.mark.parametrize("watchdog_ms", [250.0, 250.001, 300.0, 1000.0])
def test_watchdog_limit_is_the_governors_and_named_in_the_file(tmp_path, watchdog_ms):
    """The session file accepts exactly the watchdog times the governor accepts (the reference: the
    governor's own check), and refuses the others naming the file, section and key before any device
    opens (finding 11: 300 ms passed the file and was refused by the governor after connecting)."""
    from alfs.sim.sensor import REPO_ROOT
    from alfs.stim.governor import Governor
    from alfs.stim.profile import load_profile
    from alfs.stim.sim import SimStimulator

    profile = load_profile(REPO_ROOT / "profiles" / "sim_participant.toml")
    try:
        Governor(profile, SimStimulator(), watchdog_s=watchdog_ms / 1e3, install_exit_handlers=False,
                 threads=False)
        governor_ok = True
    except ConfigError:
        governor_ok = False
    p = write(tmp_path, GOOD.replace("[stimulation]", f"[stimulation]\nwatchdog_ms = {watchdog_ms!r}"))
    if governor_ok:
        assert SessionSettings.load(p).stimulation.watchdog_ms == watchdog_ms
    else:
        with pytest.raises(ConfigError, match=r"\[stimulation\] watchdog_ms = .*: expected a number > 10 and "
                                              r"<= 250") as exc:
            SessionSettings.load(p)
        assert str(p) in str(exc.value)
    assert governor_ok == (watchdog_ms <= 250.0)
