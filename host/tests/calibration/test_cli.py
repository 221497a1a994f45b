"""`alfs calibrate` argument and input errors (the simulated run is in test_sim_calibration.py)."""
import pytest

from alfs.cli import build_parser, main


def test_registered():
    args = build_parser().parse_args(["calibrate", "--port", "loop://", "--yes"])
    assert args.func.__module__ == "alfs.cli.cmd_calibrate" and args.yes and args.port == "loop://"


def test_bad_protocol_file_is_reported(tmp_path, capsys):
    bad = tmp_path / "p.toml"
    bad.write_text('format = "alfs-calibration-protocol"\nversion = 3\n')
    assert main(["calibrate", "--port", "loop://", "--yes", "--protocol", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "alfs calibrate: error:" in err and str(bad) in err and "version" in err


def test_no_terminal_needs_yes(tmp_path, capsys, monkeypatch):
    import io
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert main(["calibrate", "--port", "loop://"]) == 2
    assert "--yes or --script" in capsys.readouterr().err


@pytest.mark.parametrize("extra", [[], ["--sensor-id", "x"]])
def test_nothing_answered_says_so(tmp_path, capsys, extra):
    """loop:// carries nothing but our own IDENTIFY requests: said as such, with or without
    --sensor-id (suggesting --sensor-id would send the person the wrong way)."""
    out = tmp_path / "r.json"
    assert main(["calibrate", "--port", "loop://", "--yes", "--out", str(out)] + extra) == 2
    err = capsys.readouterr().err
    assert "nothing answered on loop://" in err and "switched on (and paired" in err and "firmware flashed" in err
    assert "--sensor-id" not in err
    assert not out.exists()


def test_console_operator_guides_the_person(tmp_path, quick_protocol):
    """The interactive operator: one prompt per step naming mass, axis and lever position, live reading."""
    import io

    from calibration_fakes import FakeClock, FakeSensor
    from rich.console import Console

    from alfs.calibration.calibrate import run_calibration
    from alfs.cli.cmd_calibrate import ConsoleOperator

    prompts = []

    def answer(prompt):
        prompts.append(prompt)
        return ""  # Enter: done

    buf = io.StringIO()
    op = ConsoleOperator(console=Console(file=buf, width=120, force_terminal=False), input_fn=answer)
    sensor = FakeSensor()
    res = run_calibration(sensor, quick_protocol, op, sensor_id="x", actuator=sensor,
                          record_path=tmp_path / "r.json", clock=FakeClock(sensor))
    assert res.record_path.is_file()
    out = buf.getvalue()
    assert len(prompts) == 1 + len(quick_protocol.steps)  # tare + each step
    assert "Remove every mass from both levers" in out
    assert "Step 2/28" in out and "hang 5 kg in total on the tangential lever at the tangential hook" in out
    assert "(unload, cycle 1)" in out and "remove every mass from the radial lever" in out
    assert out.count("averaged") == 1 + len(quick_protocol.steps)


def test_console_operator_skip_and_abort_words():
    from alfs.cli.cmd_calibrate import ConsoleOperator
    from rich.console import Console
    import io

    answers = iter(["what", "s", "q"])
    op = ConsoleOperator(console=Console(file=io.StringIO()), input_fn=lambda p: next(answers))
    assert op.tare_request() == "skip"  # "what" is asked again
    assert op.tare_request() == "abort"


@pytest.fixture
def pty(tmp_path):
    import sys
    sys.path.insert(0, str(__import__("pathlib").Path(__file__).parents[1] / "link"))
    from alfs_link_testkit import PtyPort
    p = PtyPort(tmp_path)
    yield p
    p.close()


def _device(pty, **kw):
    from alfs_link_testkit import FakeDevice
    dev = FakeDevice(pty.master, **kw)
    dev.start()
    return dev


def test_sensor_without_board_id_needs_a_sensor_id(tmp_path, capsys, pty):
    """The sensor answers IDENTIFY but its EEPROM id was never set: --sensor-id is the way out."""
    from alfs.protocol import IdentifyFrame
    dev = _device(pty, identity=IdentifyFrame(1, 0, 0, 0x1234ABCD, 0xFFFFFFFF, 576))
    try:
        assert main(["calibrate", "--port", pty.path, "--yes", "--out", str(tmp_path / "r.json")]) == 2
    finally:
        dev.stop()
    err = capsys.readouterr().err
    assert "reports no board id" in err and "--sensor-id NAME" in err
    assert not (tmp_path / "r.json").exists()


def test_streaming_sensor_that_does_not_identify_needs_a_sensor_id(tmp_path, capsys, pty):
    dev = _device(pty, mode="silent", stream_hz=(80.0, 93.4))
    try:
        assert main(["calibrate", "--port", pty.path, "--yes", "--out", str(tmp_path / "r.json")]) == 2
    finally:
        dev.stop()
    err = capsys.readouterr().err
    assert "did not answer IDENTIFY" in err and "--sensor-id NAME" in err and "nothing answered" not in err


@pytest.fixture
def unwritable_dir(tmp_path):
    """A folder nobody can create files in: chmod 0500 when not root; /sys otherwise (root ignores modes)."""
    import pathlib
    import tempfile
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o500)
    try:
        tempfile.mkstemp(dir=d)
    except OSError:
        yield d
        d.chmod(0o700)
        return
    d.chmod(0o700)
    yield pathlib.Path("/sys")


@pytest.mark.parametrize("make, flag, match", [
    (lambda t, ro: ["--out", str(ro / "r.json")], "--out", "cannot write in"),
    (lambda t, ro: ["--out", str(t)], "--out", "is a directory"),
    (lambda t, ro: ["--out", str(t / "file.json" / "r.json")], "--out", "is a file, expected a folder"),
    (lambda t, ro: ["--out", str(t / "old.json")], "--out", "the file exists; a calibration record is never overwritten"),
    (lambda t, ro: ["--out", str(t / "r.json"), "--report", str(ro / "r.md")], "--report", "cannot write in"),
])
def test_unwritable_outputs_are_refused_before_anything_is_measured(tmp_path, capsys, unwritable_dir, make, flag,
                                                                    match):
    (tmp_path / "file.json").write_text("{}")
    (tmp_path / "old.json").write_text("{}")
    rc = main(["calibrate", "--port", "/dev/alfs-nonexistent", "--yes"] + make(tmp_path, unwritable_dir))
    err = capsys.readouterr().err
    assert rc == 2 and flag in err and match in err
    assert "does not exist" not in err       # refused before the port was even opened
    assert (tmp_path / "old.json").read_text() == "{}"


def test_console_operator_redo_words():
    from alfs.cli.cmd_calibrate import ConsoleOperator
    from rich.console import Console
    import io

    answers = iter(["x", "r", "q"])
    buf = io.StringIO()
    op = ConsoleOperator(console=Console(file=buf), input_fn=lambda p: next(answers))
    step = type("S", (), {"index": 3})()
    assert op.redo(step, "the tangential channel changed by +7 counts") == "redo"   # "x" is asked again
    assert op.redo(step, "again") == "abort"
    assert "Step 3 does not look right" in buf.getvalue() and "+7 counts" in buf.getvalue()


def test_ctrl_c_while_the_report_is_written_keeps_the_record_and_says_where(tmp_path, quick_protocol, monkeypatch):
    from calibration_fakes import FakeClock, FakeSensor

    from alfs.calibration import report
    from alfs.calibration.calibrate import SavedFiles, run_calibration
    from alfs.calibration.operator import ScriptedOperator

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(report, "markdown_report", interrupted)
    sensor = FakeSensor()
    files = SavedFiles()
    with pytest.raises(KeyboardInterrupt):
        run_calibration(sensor, quick_protocol, ScriptedOperator(), sensor_id="x", actuator=sensor,
                        record_path=tmp_path / "r.json", clock=FakeClock(sensor), files=files)
    assert files.record_path == tmp_path / "r.json" and files.record_path.is_file()
    assert files.report_path is None
    assert files.lines(interrupted=True) == ["report: NOT written (interrupted)", f"record: {tmp_path / 'r.json'}"]
    assert SavedFiles().lines(interrupted=True) == ["nothing was saved"] and SavedFiles().lines() == []
