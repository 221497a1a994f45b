"""The session's commands refuse ordinary mistakes with one line naming the file or option (no traceback)."""
from alfs.cli import main as alfs_main


def test_session_needs_a_session_file(capsys):
    assert alfs_main(["session"]) == 2
    err = capsys.readouterr().err
    assert "--session FILE is required" in err and "Traceback" not in err


def test_session_file_errors_name_the_file(tmp_path, capsys):
    bad = tmp_path / "s.toml"
    bad.write_text('format = "alfs-session"\nversion = 1\n[phase]\nlead_ms = -5\n')
    assert alfs_main(["session", "--session", str(bad), "--port", "/dev/null-port"]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "lead_ms" in err and "Traceback" not in err


def test_session_without_calibration_is_refused(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('format = "alfs-session"\nversion = 1\n[control]\nfusion = "full"\n[emg]\nenabled = false\n'
                 '[sensor]\nport = "/dev/ttyS0"\n[stimulation]\nprofile = "../../profiles/x.toml"\n')
    assert alfs_main(["session", "--session", str(f), "--no-stimulation"]) == 2
    assert "profile" in capsys.readouterr().err        # the first missing thing is named


def test_replay_and_report_refuse_a_file_that_is_not_a_recording(tmp_path, capsys):
    f = tmp_path / "not.h5"
    f.write_text("hello")
    for cmd in (["replay", str(f)], ["report", str(f)]):
        assert alfs_main(cmd) == 2
        err = capsys.readouterr().err
        assert str(f) in err and "not an HDF5 file" in err and "Traceback" not in err


def test_replay_set_option_is_checked(tmp_path, capsys):
    f = tmp_path / "missing.h5"
    assert alfs_main(["replay", str(f), "--set", "nodot=3"]) == 2
    assert "expected section.key=value" in capsys.readouterr().err


def _session_file(tmp_path):
    """A valid session file whose devices do not exist: a --record refusal must come before any of them."""
    f = tmp_path / "s.toml"
    f.write_text('format = "alfs-session"\nversion = 1\n[control]\nfusion = "full"\n[emg]\nenabled = false\n'
                 '[sensor]\nport = "/dev/alfs-no-such-sensor"\n'
                 '[stimulation]\nstimulator = "rehastim2:/dev/alfs-no-such-stimulator"\n')
    return f


def test_record_path_refused_before_any_device_is_opened(tmp_path, capsys):
    """Review 35525ed finding 19: the --record path was checked after the sensor, EMG, stimulator and re-tare,
    and a path under a file was called a missing folder."""
    f = _session_file(tmp_path)
    existing = tmp_path / "old.h5"
    existing.write_bytes(b"x")
    cases = [(existing, "already exists"), (tmp_path, "is a folder"),
             (f / "x.h5", f"{f} is a file, expected a folder"),
             (tmp_path / "nodir" / "x.h5", "does not exist: create it first")]
    for path, message in cases:
        assert alfs_main(["session", "--session", str(f), "--record", str(path)]) == 2
        err = capsys.readouterr().err
        assert f"--record {path}" in err and message in err, err
        assert "no-such-sensor" not in err and "Traceback" not in err
    assert existing.read_bytes() == b"x"


def test_calibration_naming_a_profile_is_not_called_corrupt(tmp_path, capsys):
    """Review 35525ed finding 23: `calibration = "p01.toml"` (a profile) said "the calibration record is
    corrupt (not valid JSON ...)"."""
    from alfs.sim.sensor import REPO_ROOT
    f = tmp_path / "s.toml"
    prof = REPO_ROOT / "profiles" / "sim_participant.toml"
    f.write_text('format = "alfs-session"\nversion = 1\n[control]\nfusion = "full"\n[emg]\nenabled = false\n'
                 f'[sensor]\nport = "/dev/alfs-no-such-sensor"\ncalibration = "{prof}"\n'
                 f'[stimulation]\nprofile = "{prof}"\n')
    assert alfs_main(["session", "--session", str(f), "--no-stimulation", "--record", str(tmp_path / "r.h5")]) == 2
    err = capsys.readouterr().err
    assert "[sensor] calibration" in err and "is not a calibration record (a stimulation profile)" in err, err
    assert "corrupt" not in err and "Traceback" not in err


def test_stimulator_on_the_sensors_port_is_refused_before_opening(tmp_path, capsys):
    """Review 35525ed finding 12: `--stimulator rehastim2:<the sensor's port>` failed late with "the port is
    gone ... multiple access on port?" quoting the session file's spec."""
    from alfs.sim.sensor import REPO_ROOT
    f = tmp_path / "s.toml"
    rec = REPO_ROOT / "calibration" / "records" / "sim-default_example.json"
    prof = REPO_ROOT / "profiles" / "sim_participant.toml"
    f.write_text('format = "alfs-session"\nversion = 1\n[control]\nfusion = "full"\n[emg]\nenabled = false\n'
                 f'[sensor]\nport = "/dev/alfs-sensor-x"\ncalibration = "{rec}"\n'
                 f'[stimulation]\nprofile = "{prof}"\nstimulator = "rehastim2:/dev/alfs-stim-y"\n')
    assert alfs_main(["session", "--session", str(f), "--stimulator", "rehastim2:/dev/alfs-sensor-x",
                      "--record", str(tmp_path / "r.h5")]) == 2
    err = capsys.readouterr().err
    assert "--stimulator 'rehastim2:/dev/alfs-sensor-x' names the sensor's own port (/dev/alfs-sensor-x)" in err, err
    assert "alfs-stim-y" not in err and "Traceback" not in err
