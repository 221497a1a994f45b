"""`alfs sim-stimulator rehastim2` as a user runs it (review 35525ed, finding 23): with --log the control
socket is beside the log, as --help says (it was in a new /tmp/alfs-simstim-* folder), and no folder
is left behind after exit (several from earlier runs were); without --log the temporary folder, log
and socket, is removed at exit.

Reference: the files on disk while it runs and after SIGTERM; the socket's mode (0600, docs/safety.md S21).
"""
import os
import signal
import stat
import subprocess
import sys
from pathlib import Path

from alfs.sim.rehastim2 import READY_PREFIX, control_beside


def _start(tmpdir, *args):
    """The simulator with its own TMPDIR (other programs on the machine make and remove alfs-simstim-*
    folders in /tmp at the same time)."""
    tmpdir.mkdir(exist_ok=True)
    env = dict(os.environ, TMPDIR=str(tmpdir))
    p = subprocess.Popen([sys.executable, "-m", "alfs", "sim-stimulator", "rehastim2", *args],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    port = p.stdout.readline().strip()
    ready = p.stdout.readline()
    assert ready.startswith(READY_PREFIX), (port, ready, p.stderr.read() if p.poll() is not None else "")
    fields = dict(kv.split("=", 1) for kv in ready[len(READY_PREFIX):].split())
    return p, fields


def _stop(p):
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=20)
    assert p.returncode == 0, err


def test_control_socket_beside_the_log_and_nothing_left_behind(tmp_path):
    tmpdir = tmp_path / "tmp"
    log = tmp_path / "stim0.jsonl"
    p, fields = _start(tmpdir, "--log", str(log))
    try:
        sock = Path(fields["control"])
        assert sock == tmp_path / "stim0.control.sock"
        assert stat.S_ISSOCK(sock.stat().st_mode) and stat.S_IMODE(sock.stat().st_mode) == 0o600
        assert list(tmpdir.iterdir()) == []                  # no temporary folder for it
    finally:
        _stop(p)
    assert log.is_file() and log.read_text().strip()        # the log is kept
    assert not sock.exists() and list(tmpdir.iterdir()) == []


def test_without_a_log_the_temporary_folder_goes_at_exit(tmp_path):
    tmpdir = tmp_path / "tmp"
    p, fields = _start(tmpdir)
    try:
        folder = Path(fields["log"]).parent
        assert folder.parent == tmpdir and folder.name.startswith("alfs-simstim-")
        assert Path(fields["control"]).parent == folder and folder.is_dir()
    finally:
        _stop(p)
    assert not folder.exists() and list(tmpdir.iterdir()) == []


def test_a_log_path_too_long_for_a_socket_falls_back(tmp_path):
    deep = tmp_path / ("d" * 100) / "stim.jsonl"
    assert control_beside(deep) is None
    assert control_beside(tmp_path / "s.jsonl") == tmp_path / "s.control.sock"
