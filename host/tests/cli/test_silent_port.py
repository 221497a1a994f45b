"""A port where nothing answers (wrong port, Uno not flashed, wrong baud rate) is said to be one, by
`alfs check-sensor` as by `alfs calibrate`, never blamed on the HX711 wiring (review 35525ed,
finding 20: check-sensor printed a per-chip "no data (TIMEOUT flag)" verdict although no frame, and so
no flag, had arrived).

Reference: a pty whose other end we hold: silent, or sending bytes that are not ALFS frames.
"""
import os
import threading

import pytest

from alfs.cli import main


@pytest.fixture
def pty_port():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)           # the command opens it by name, as a user's --port
    stop = threading.Event()
    noise = {"bytes": b""}

    def drain_and_send():     # read what the host sends (so its writes never block), send noise if asked
        while not stop.is_set():
            try:
                os.read(master, 4096)
            except BlockingIOError:
                pass
            except OSError:   # EIO while the host has the port closed
                pass
            if noise["bytes"]:
                try:
                    os.write(master, noise["bytes"])
                except OSError:
                    pass
            stop.wait(0.05)
    os.set_blocking(master, False)
    t = threading.Thread(target=drain_and_send, daemon=True)
    t.start()
    yield path, noise
    stop.set()
    t.join(2)
    os.close(master)


def _check(capsys, argv):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_check_sensor_on_a_silent_port_says_nothing_answered(pty_port, capsys):
    path, _ = pty_port
    rc, out, err = _check(capsys, ["check-sensor", "--port", path, "--no-press"])
    assert rc == 2
    assert "nothing answered on " + path in err and "no frame at all" in err
    assert "is the ALFS firmware flashed" in err and "57600 baud" in err and "its port" in err
    assert "chip 0" not in out and "TIMEOUT" not in out + err and "HX711" not in out + err   # no per-chip verdict
    assert "no answer to IDENTIFY" not in out


def test_check_sensor_on_bytes_that_never_decode_says_wrong_baud(pty_port, capsys):
    path, noise = pty_port
    noise["bytes"] = bytes(range(7, 250, 3))       # no 0xA5-framed ALFS frame in it
    rc, out, err = _check(capsys, ["check-sensor", "--port", path, "--no-press"])
    assert rc == 2 and "bytes but no valid frame: wrong baud rate" in err and "chip 0" not in out


def test_calibrate_says_the_same(pty_port, capsys, tmp_path):
    path, _ = pty_port
    rc, out, err = _check(capsys, ["calibrate", "--port", path, "--yes", "--out", str(tmp_path / "r.json")])
    assert rc == 2 and "nothing answered on " + path in err and "is the ALFS firmware flashed" in err
