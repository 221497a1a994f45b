"""`alfs sim-sensor --pushes` (review 35525ed, finding 17): the reference propulsion cycle, restarted
whenever a host opens the port, so a session that opens late still finds the rim unloaded for its
re-tare and then pushes; and a load profile saved by a spreadsheet with a UTF-8 byte-order mark
(finding 23).

References: the profile's own schedule (`CycleSchedule.forces_at`, the Python side that wrote the CSV)
against the forces the firmware's counts give through the load-cell model's inverse
(`LoadCellModel.forces_from_counts`; the harness's C model converted them), on device time measured
from the moment the host opened the port (the harness's simulated clock).
"""
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from alfs.cli.cmd_sim_sensor import write_pushes_profile
from alfs.control.reference_cycle import default_cycle
from alfs.errors import ConfigError
from alfs.link import SensorLink
from alfs.protocol import SampleFrame
from alfs.session.sim_cycle import CycleSchedule
from alfs.sim.sensor import LoadCellModel, SimulatedSensor

REST_S = 2.0


def _samples(link, until_us, timeout_s=60.0):
    """(t_us, chip, value) of the settled samples up to device time until_us."""
    out = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        rx = link.read(0.2)
        if rx is None or not isinstance(rx.frame, SampleFrame):
            continue
        f = rx.frame
        if not f.timeout and not f.settling:
            out.append((f.t_us, f.chip, f.value))
        if f.t_us >= until_us:
            return out
    pytest.fail(f"device time did not reach {until_us} us (last {out[-1:] })")


def _forces(samples, t_open_us):
    """Per chip: (t_s since open, value); then both axes on chip 0's times through the model inverse."""
    model = LoadCellModel()
    t = {c: np.array([s[0] for s in samples if s[1] == c], float) for c in (0, 1)}
    v = {c: np.array([s[2] for s in samples if s[1] == c], float) for c in (0, 1)}
    t0 = t[0]
    v1 = np.interp(t0, t[1], v[1])
    f = np.array([model.forces_from_counts(a, b) for a, b in zip(v[0], v1)])
    return (t0 - t_open_us) / 1e6, f[:, 0], f[:, 1]


def test_pushes_start_after_the_rest_counted_from_the_hosts_open(product_elf, tmp_path):
    csv = tmp_path / "pushes.csv"
    period_s, n = write_pushes_profile(csv, 0.8, 4, 0.0, REST_S, seed=1)
    assert (period_s, n) == (0.8, 4)
    schedule = CycleSchedule.steady(0.8, 4, rest_s=REST_S)
    cycle = default_cycle()
    with SimulatedSensor(elf=product_elf, realtime=False, profile_csv=csv, profile_from_open=True) as sim:
        sim.wait_sim_time_us(6_000_000)      # nobody listens for longer than the profile: it has not been used
        t_before_us = sim.sim_time_us()
        with SensorLink(sim.port, identify_on_connect=False) as link:
            samples = _samples(link, t_before_us + int((schedule.end_s + 0.5) * 1e6))
            uart = sim.stats()["uart"]
    # the open as the harness saw it (simulated time; fast mode runs on while the host opens the port, so
    # a clock read before opening can be a large fraction of a second early on a loaded machine)
    t_open_us = uart["last_open_us"]
    assert uart["host_opens"] == 1 and t_open_us >= t_before_us
    t_s, ft, fr = _forces(samples, t_open_us)
    rest = (t_s > 0.3) & (t_s < REST_S - 0.05)
    assert rest.sum() > 100 and np.abs(ft[rest]).max() < 1.0 and np.abs(fr[rest]).max() < 1.0
    pushing = (t_s > REST_S) & (t_s < schedule.end_s)
    ref_t, ref_r = schedule.forces_at(cycle, t_s[pushing])
    assert ref_t.max() > 20.0                                    # the reference cycle does push
    rms_t = np.sqrt(np.mean((ft[pushing] - ref_t) ** 2))
    rms_r = np.sqrt(np.mean((fr[pushing] - ref_r) ** 2))
    # 12.5 ms conversion period at 80 SPS against forces that change by up to ~1 N/ms, the cells'
    # non-linearity/hysteresis (0.05 % FS) and cross-talk: well under the 39 N peak
    assert rms_t < 2.5 and rms_r < 2.5, (rms_t, rms_r)


def test_a_profile_with_a_utf8_byte_order_mark_loads(product_elf, tmp_path):
    plain, bom = tmp_path / "plain.csv", tmp_path / "bom.csv"
    text = "t_s,tangential_n,radial_n\r\n0,25,-5\r\n100,25,-5\r\n"      # as a spreadsheet writes it
    plain.write_bytes(text.encode())
    bom.write_bytes(b"\xef\xbb\xbf" + text.encode())
    for path in (plain, bom):
        with SimulatedSensor(elf=product_elf, realtime=False, hold=True, profile_csv=path) as sim:
            with SensorLink(sim.port, identify_on_connect=False) as link:
                sim.release()
                samples = _samples(link, 1_500_000)
        _, ft, fr = _forces([s for s in samples if s[0] > 1_000_000], 0)
        assert np.median(ft) == pytest.approx(25.0, abs=0.3) and np.median(fr) == pytest.approx(-5.0, abs=0.3)


def test_profile_from_open_needs_a_profile():
    with pytest.raises(ConfigError, match="profile_from_open"):
        SimulatedSensor(profile_from_open=True)


def test_cli_prints_port_control_socket_and_the_pushes(product_elf, tmp_path):
    """The user needs the control socket (forces, faults) and to know what the pushes are."""
    alfs = os.path.join(os.path.dirname(sys.executable), "alfs")
    p = subprocess.Popen([alfs, "sim-sensor", "--pushes", "--fast", "--cycles", "3", "--elf", str(product_elf),
                          "--link", str(tmp_path / "alfs0")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [p.stdout.readline() for _ in range(4)]
        assert lines[2].startswith("control socket: "), lines
        sock = lines[2].split("control socket: ")[1].split()[0]
        assert os.stat(sock).st_mode & 0o777 == 0o600
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as c:    # a second client: the user's
            c.settimeout(10)
            c.connect(sock)
            c.sendall(b"force 30 10\n")
            assert c.makefile().readline().startswith("ok t_us=")
    finally:
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=20)
    assert p.returncode == 0, err
    assert lines[0].startswith("/dev/pts/")
    assert lines[1].strip() == f"(linked as {tmp_path / 'alfs0'})"
    assert "3 cycles of 0.8 s" in lines[3] and "8 s after each open" in lines[3]
    assert not os.path.exists(sock) and not os.path.exists(os.path.dirname(sock))     # removed at exit


def test_cli_refuses_cycle_options_without_pushes(capsys):
    from alfs.cli import main
    assert main(["sim-sensor", "--cycles", "3"]) == 2
    assert "--cycles: only with --pushes" in capsys.readouterr().err
