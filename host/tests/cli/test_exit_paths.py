"""Exit codes that say what happened, Ctrl-C while the command loads, and a closed standard output
(review 35525ed, finding 21; the codes are docs/cli.md's table).

References: the documented table (1 is only ever a bug, so a failed check must not use it); a real
closed pipe (the reader's end closed after one line, as `| head -1` does) and the files the command
wrote, read back.
"""
import json
import os
import subprocess
import sys

import pytest

import alfs.cli as cli
from alfs.cli import EXIT_CHECK_FAILED, EXIT_INTERRUPTED, EXIT_OUTPUT_CLOSED, main

ALFS = [sys.executable, "-m", "alfs"]


def test_exit_codes_are_distinct():
    codes = [cli.EXIT_OK, cli.EXIT_BUG, cli.EXIT_ERROR, EXIT_CHECK_FAILED, EXIT_INTERRUPTED, EXIT_OUTPUT_CLOSED]
    assert len(set(codes)) == len(codes) and EXIT_CHECK_FAILED not in (1, 2, 3)
    assert EXIT_OUTPUT_CLOSED == 128 + 13          # SIGPIPE, as a shell reports a program a closed pipe ended


def test_ctrl_c_while_the_commands_load_is_one_line(monkeypatch, capsys):
    """Ctrl-C ~1 s after `alfs session ...` landed in an import inside build_parser: a traceback."""
    real = cli.importlib.import_module

    def interrupted(name, *a, **k):
        if name.startswith("alfs.cli.cmd_"):
            raise KeyboardInterrupt
        return real(name, *a, **k)
    monkeypatch.setattr(cli.importlib, "import_module", interrupted)
    assert main(["session", "--session", "x.toml"]) == EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert err.strip() == "alfs: interrupted" and "Traceback" not in err


def _first_line_then_close(argv, timeout_s=120):
    """Run alfs with stdout a pipe; read one line, then close the reading end (`| head -1`)."""
    p = subprocess.Popen(ALFS + argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = p.stdout.readline()
    p.stdout.close()
    err = p.stderr.read().decode()
    p.wait(timeout_s)
    return first.decode(), err, p.returncode


def _quiet(err):
    for bad in ("Broken pipe", "Traceback", "Exception ignored", "BrokenPipeError"):
        assert bad not in err, err


def test_check_sensor_into_a_closed_pipe_ends_quietly():
    first, err, rc = _first_line_then_close(["check-sensor", "--sim", "--fast", "--no-press"])
    assert first.startswith("check-sensor: /dev/pts/")
    assert rc == EXIT_OUTPUT_CLOSED
    _quiet(err)


def test_calibrate_into_a_closed_pipe_keeps_its_record_and_says_where(tmp_path):
    out = tmp_path / "cal.json"
    first, err, rc = _first_line_then_close(["calibrate", "--sim", "--yes", "--out", str(out)])
    assert first.strip()
    assert rc == 0, err
    _quiet(err)
    assert json.loads(out.read_text())["sensor_id"] == "sim"          # the record, complete
    assert (tmp_path / "cal.md").is_file()
    assert f"record: {out}" in err and f"report: {tmp_path / 'cal.md'}" in err    # said on stderr instead


def test_a_broken_pipe_that_is_not_stdout_is_an_ordinary_error(monkeypatch, capsys):
    """A simulator's socket closing is not `| head`: one line naming it, exit 2."""
    def func(args):
        raise BrokenPipeError(32, "Broken pipe", "/tmp/x/control.sock")
    real = cli.build_parser

    def patched():
        parser = real()
        parser._subparsers._group_actions[0].choices["reproduce"].set_defaults(func=func)
        return parser
    monkeypatch.setattr(cli, "build_parser", patched)
    assert main(["reproduce"]) == 2
    assert "/tmp/x/control.sock" in capsys.readouterr().err
