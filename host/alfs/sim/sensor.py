"""The simulated ALFS sensor: the firmware ELF running on a simavr Uno with two modelled HX711/load cells.

`SimulatedSensor` spawns ``hil_tests/simuno/build/alfs-simuno`` (built by ``make -C hil_tests/simuno``,
which ``tools/bootstrap.sh`` runs), finds the pty the simulated UART is on (open it like ``/dev/rfcomm0``:
``serial.serial_for_url(sensor.port, baudrate=57600)``) and drives the harness's control socket
(forces, dead chips, board faults, rates, supply voltage, a stalled main loop, time, counters). The
process is always ended: on ``stop()``, on leaving the ``with`` block, and at interpreter exit.
Harness and models: docs/simulator.md.

Pacing: by default the simulation runs in real time, as the board does (for people: `alfs sim-sensor`,
`alfs demo`). ``realtime=False`` runs it as fast as the machine can (about 15x real time for the product
firmware here): tests and benchmarks ask for it explicitly.
"""
from __future__ import annotations

import atexit
import json
import logging
import math
import os
import socket
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from alfs.errors import ConfigError, LinkError

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[3]
"""The checkout (host/alfs/sim/sensor.py -> repo root)."""
DEFAULT_BINARY = REPO_ROOT / "hil_tests" / "simuno" / "build" / "alfs-simuno"
DEFAULT_ELF = REPO_ROOT / ".pio" / "build" / "uno_offline" / "firmware.elf"
TEST_FIRMWARE_ELF = REPO_ROOT / "hil_tests" / "simuno" / "build" / "testfw.elf"

HX711_COUNTS_FULL_SCALE = 2 ** 23
"""Counts per half range: the 24-bit code spans +-0.5*AVDD/gain (HX711 datasheet)."""


def volts_per_count(avdd_v: float = 5.0, pga_gain: int = 128) -> float:
    """Input voltage of one HX711 count: 0.5 * AVDD / gain / 2**23 (2.328 nV at 5 V, gain 128)."""
    return 0.5 * avdd_v / pga_gain / HX711_COUNTS_FULL_SCALE


def _default_gain_counts_per_n() -> tuple[float, float]:
    # A pair of 1.0 mV/V load cells rated 50 kg = 490.3 N, excited at 5 V: 5 mV / 490.3 N = 10.20 uV/N;
    # 10.20e-6 / 2.328e-9 = 4381 counts/N at gain 128. The second cell 2 % less sensitive (4297).
    return (4381.0, 4297.0)


MEMORY_MAX = 64
"""Turning points a cell's hysteresis memory keeps (``LOADCELL_MEMORY_MAX`` in the harness)."""


class CellMemory:
    """The hysteresis memory of one load cell: its reduced load history (Madelung's rules).

    ``x[0] = 0``, then the maxima and minima of ``|load|`` still alive (alternating, each pair
    wiped out once the load goes beyond the earlier extremum of the same kind), then the current
    ``|load|``. Reset when the load changes sign or returns to zero. The same algorithm, operation
    for operation, as ``memory_feed`` in ``hil_tests/simuno/src/loadcell.c``.
    """

    __slots__ = ("sign", "x")

    def __init__(self):
        self.reset()

    def reset(self):
        self.sign = 0
        self.x = [0.0]

    def feed(self, x: float) -> None:
        L = self.x
        if len(L) == 1:
            if x > 0.0:
                L.append(x)
            return
        last, prev = L[-1], L[-2]
        rising = last > prev
        if (rising and x >= last) or (not rising and x <= last):
            L[-1] = x
        else:
            if len(L) == MEMORY_MAX:  # full: forget the newest inner loop
                L[-3] = L[-1]
                del L[-2:]
            L.append(x)
        while len(L) >= 3:
            a, b, c = L[-3], L[-2], L[-1]
            if (c > b and c >= a) or (c < b and c <= a):
                L[-3] = c
                del L[-2:]
            else:
                break


@dataclass(frozen=True)
class LoadCellModel:
    """Forces to HX711 counts for the two load cells (the truth the host does not know).

    Per cell i (0 tangential, 1 radial), at PGA gain 128::

        u_i      = sum_j crosstalk[i][j] * force_j                (the load the cell bears, N)
        counts_i = offset_i + gain_i * (u_i + nl_i(u_i) + hy_i(u_i, memory_i))
        nl(u)    = 4 * (NL/100) * u * (1 - |u|/R)                  (terminal-line non-linearity)
        hy       = sign(u) * (0.02*H/R) * (sum_k sign(d_k) d_k**2 - R*x),  x = min(|u|, R)

    plus input noise of ``noise_nv_rms`` (HX711 datasheet: 90 nV rms at 80 SPS, gain 128, i.e.
    38.6 counts rms at AVDD 5 V), clipped to the 24-bit range.

    ``nl`` is zero at no load and at the rated load R (the terminal line) and largest, NL % of R,
    at R/2. ``hy`` is a Preisach model of uniform density on 0 <= beta <= alpha <= R (d_k: the
    segments of the cell's reduced load history, :class:`CellMemory`): loading 0 -> R gives -H/2 %
    of R at R/2, unloading R -> 0 +H/2 %, a loading/unloading difference of H % of R (the
    datasheet definition); a partial cycle 0 -> M -> 0 gives H % of R times (M/R)**2; none beyond R.
    The harness feeds each cell's memory with its load at every conversion of that cell's chip.

    Attributes
    ----------
    gain_counts_per_n : tuple of 2 float
        Counts per N at gain 128. Default: 1.0 mV/V cells rated 490.3 N at 5 V excitation (4381, 4297).
    offset_counts : tuple of 2 float
        Zero-load counts at gain 128 (bridge imbalance and ADC offset), a few 10^4.
    crosstalk : ((1, x01), (x10, 1))
        Share of each force seen by the other cell (1-2 % in instrumented pushrims).
    noise_nv_rms : float
        Input-referred noise, nV rms.
    rated_force_n : tuple of 2 float
        Rated capacity R of each cell, N. Default 50 kg = 490.3 N.
    nonlinearity_pct_fs : tuple of 2 float
        Terminal-line non-linearity NL, % of rated output (signed: negative bends the other way).
        Default 0.05 %: typical datasheet class value of small aluminium single-point / bending-beam
        cells (the paper's GML-692 datasheet was not available).
    hysteresis_pct_fs : tuple of 2 float
        Hysteresis H, % of rated output (>= 0). Default 0.05 % (same datasheet class).
    """

    gain_counts_per_n: tuple[float, float] = _default_gain_counts_per_n()
    offset_counts: tuple[float, float] = (31250.0, -18400.0)
    crosstalk: tuple[tuple[float, float], tuple[float, float]] = ((1.0, 0.015), (-0.012, 1.0))
    noise_nv_rms: float = 90.0
    rated_force_n: tuple[float, float] = (490.3, 490.3)
    nonlinearity_pct_fs: tuple[float, float] = (0.05, 0.05)
    hysteresis_pct_fs: tuple[float, float] = (0.05, 0.05)

    def __post_init__(self):
        x = self.crosstalk
        if len(x) != 2 or any(len(r) != 2 for r in x) or x[0][0] != 1 or x[1][1] != 1:
            raise ConfigError(f"LoadCellModel.crosstalk: expected ((1, x01), (x10, 1)), got {x!r}")
        if len(self.gain_counts_per_n) != 2 or len(self.offset_counts) != 2:
            raise ConfigError("LoadCellModel: gain_counts_per_n and offset_counts need two values each")
        if self.noise_nv_rms < 0:
            raise ConfigError(f"LoadCellModel.noise_nv_rms: expected >= 0, got {self.noise_nv_rms}")
        for name, lo in (("rated_force_n", None), ("nonlinearity_pct_fs", -10.0), ("hysteresis_pct_fs", 0.0)):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(float(e)) for e in v):
                raise ConfigError(f"LoadCellModel.{name}: expected two finite numbers, got {v!r}")
            if lo is None and not all(e > 0 for e in v):
                raise ConfigError(f"LoadCellModel.{name}: expected two positive forces in N, got {v!r}")
            if lo is not None and not all(lo <= e <= 10.0 for e in v):
                raise ConfigError(f"LoadCellModel.{name}: expected two values in {lo:g}..10 % of rated output, "
                                  f"got {v!r}")

    def cell_load_n(self, i: int, tangential_n: float, radial_n: float) -> float:
        """u_i: the load cell i bears, N."""
        return self.crosstalk[i][0] * tangential_n + self.crosstalk[i][1] * radial_n

    def nonlinearity_n(self, i: int, u: float) -> float:
        """nl_i(u), N."""
        k = 0.04 * self.nonlinearity_pct_fs[i]
        return k * u * (1.0 - abs(u) / self.rated_force_n[i])

    def hysteresis_n(self, i: int, u: float, memory: CellMemory) -> float:
        """Feed load u (N) into cell i's ``memory``; returns hy_i, N (as the harness does)."""
        hy = self.hysteresis_pct_fs[i]
        if hy == 0.0:
            return 0.0
        r = self.rated_force_n[i]
        sign = (u > 0.0) - (u < 0.0)
        if sign != memory.sign:
            memory.reset()
            memory.sign = sign
        x = abs(u)
        if x > r:
            x = r
        memory.feed(x)
        s = 0.0
        L = memory.x
        for k in range(1, len(L)):
            d = L[k] - L[k - 1]
            s += d * d if d > 0.0 else -(d * d)
        return sign * (0.02 * hy / r) * (s - r * x)

    def output_n(self, i: int, tangential_n: float, radial_n: float, memory: CellMemory | None = None) -> float:
        """u + nl + hy of cell i in N (``memory`` updated; None: a fresh one, loading from zero)."""
        u = self.cell_load_n(i, tangential_n, radial_n)
        nl = self.nonlinearity_n(i, u)
        hy = self.hysteresis_n(i, u, CellMemory() if memory is None else memory)
        return u + nl + hy

    def new_memory(self) -> tuple[CellMemory, CellMemory]:
        """Fresh hysteresis memories of both cells (the harness's state at start-up)."""
        return (CellMemory(), CellMemory())

    def expected_counts(self, tangential_n: float, radial_n: float, pga_gain: int = 128, memory=None):
        """Noise-free counts (before clipping and rounding) the two cells give for these forces, as a tuple.

        Without ``memory`` each cell is loaded monotonically from zero (a fresh memory): the static
        curve. With ``memory`` (from `new_memory`, fed with every force of a history in order, as the
        harness feeds it at every conversion) the result includes the hysteresis of that history.
        Exactly the harness's arithmetic (``loadcell_convert`` without the noise).
        """
        mem = self.new_memory() if memory is None else memory
        return tuple((self.offset_counts[i] + self.gain_counts_per_n[i] * self.output_n(i, tangential_n, radial_n, mem[i]))
                     * (pga_gain / 128.0) for i in range(2))

    def counts_along(self, forces_n, pga_gain: int = 128) -> list[tuple[float, float]]:
        """Noise-free counts for a sequence of (tangential_n, radial_n), one per conversion, with
        the hysteresis memory carried from one to the next (starting fresh)."""
        mem = self.new_memory()
        return [self.expected_counts(ft, fr, pga_gain, memory=mem) for ft, fr in forces_n]

    def forces_from_counts(self, tangential_counts: float, radial_counts: float) -> tuple[float, float]:
        """Inverse of `expected_counts` without memory (monotonic loading from zero), at gain 128."""
        u = []
        for i, c in enumerate((tangential_counts, radial_counts)):
            v = (c - self.offset_counts[i]) / self.gain_counts_per_n[i]
            r, a = self.rated_force_n[i], abs(v)
            # static curve of |u| = x: x + k x (1 - x/R), k = 0.04 NL (- 0.02 H up to R, where the
            # loading branch's hysteresis is -0.02 H x (1 - x/R)); g(R) = R, so the branch is known
            k = 0.04 * self.nonlinearity_pct_fs[i] - (0.02 * self.hysteresis_pct_fs[i] if a <= r else 0.0)
            # k/R x^2 - (1 + k) x + a = 0, the root near a (numerically stable form)
            b = 1.0 + k
            x = 2.0 * a / (b + math.sqrt(b * b - 4.0 * k * a / r))
            u.append(math.copysign(x, v))
        (p, q), (s, t) = self.crosstalk
        det = p * t - q * s
        return ((t * u[0] - q * u[1]) / det, (-s * u[0] + p * u[1]) / det)

    def noise_counts_rms(self, pga_gain: int = 128, avdd_v: float = 5.0) -> float:
        """Noise sd in counts at a PGA gain."""
        return self.noise_nv_rms * 1e-9 / volts_per_count(avdd_v, pga_gain)

    def cli_args(self) -> list[str]:
        """The harness options that set this model."""
        g, o, x = self.gain_counts_per_n, self.offset_counts, self.crosstalk

        def pair(v):
            return f"{float(v[0])!r},{float(v[1])!r}"
        return ["--gain-counts-per-n", pair(g), "--offset-counts", pair(o),
                "--crosstalk", f"{float(x[0][1])!r},{float(x[1][0])!r}", "--noise-nv", repr(float(self.noise_nv_rms)),
                "--rated-force-n", pair(self.rated_force_n), "--nonlinearity-pct-fs", pair(self.nonlinearity_pct_fs),
                "--hysteresis-pct-fs", pair(self.hysteresis_pct_fs)]


#: Board faults of the harness's HX711 model (docs/simulator.md, "Board faults").
CHIP_FAULTS = ("none", "dout_low", "dout_high", "unpowered", "unplugged")

_live: "set[SimulatedSensor]" = set()


@atexit.register
def _kill_leftovers():
    for s in list(_live):
        s.stop()


class SimulatedSensor:
    """The simulated ALFS board as a process; a context manager.

    Parameters
    ----------
    model : LoadCellModel, optional
        Load cells (default: `LoadCellModel()`).
    rates_hz : (float, float)
        Conversion rates of HX711 #0 and #1; real chips in "80 SPS" mode drift (one measured 93.4 Hz).
    realtime : bool
        Pace the simulation to the wall clock (the default, for people). False: as fast as it can
        (~15x real time for the product firmware here), which tests and benchmarks ask for.
    seed : int
        Noise seed (runs are reproducible).
    profile_csv : path, optional
        Load profile ``t_s,tangential_n,radial_n`` (linear interpolation; `set_force` overrides it; a
        UTF-8 byte-order mark before the header is allowed).
    profile_from_open : bool
        Restart the profile (its ``t_s`` = 0) whenever a host opens the port: each session finds the
        rim unloaded for the profile's first seconds (its re-tare), then the pushes.
    truth_log : path, optional
        CSV written by the harness with every conversion produced (docs/simulator.md).
    elf : path, optional
        Firmware (default: the product build ``.pio/build/uno_offline/firmware.elf``).
    binary : path, optional
        The harness (default ``hil_tests/simuno/build/alfs-simuno``).
    duration_s : float, optional
        Simulated seconds after which the harness stops by itself.
    hold : bool
        Keep the board at reset until `release()`: open the port first and nothing sent at boot is
        lost (pyserial flushes the input when it opens a port, as it would on a real link).
    port_link : path, optional
        Also make this path a symlink to the pty.
    micros_start_us : int, optional
        Start the firmware's ``micros()`` at about this value (1024 us steps, set when main() starts), to
        reach the u32 wrap (every 71.6 min) in seconds. Needs the Arduino core's
        ``timer0_overflow_count`` symbol in the ELF.
    faults : dict, optional
        Board faults from the start, ``{chip: kind}`` with kind one of `CHIP_FAULTS`
        (e.g. ``{1: "unplugged"}``); change them later with `set_fault`.
    vcc_v : float
        Supply voltage (AVCC) the firmware measures with its bandgap, 1.8..5.5 V (`set_vcc` changes it).
    clear_mcusr : bool
        Clear MCUSR at every reset as a stock Uno's bootloader (optiboot) does (default True: the
        board people have); False gives the reset flags of a board flashed over ISP.
    eeprom : path, optional
        EEPROM image (1 KiB) loaded at start if it exists and saved at the end: the board id set with
        SET_BOARD_ID survives a restart, as on the chip.
    """

    def __init__(self, model: LoadCellModel | None = None, rates_hz=(80.0, 93.4), realtime: bool = True,
                 seed: int = 1, profile_csv=None, truth_log=None, elf=None, binary=None,
                 duration_s: float | None = None, hold: bool = False, port_link=None,
                 micros_start_us: int | None = None, start_timeout_s: float = 10.0,
                 faults: dict | None = None, vcc_v: float = 5.0, clear_mcusr: bool = True, eeprom=None,
                 profile_from_open: bool = False):
        self.model = model or LoadCellModel()
        if len(rates_hz) != 2 or not all(0.1 <= float(r) <= 1000 for r in rates_hz):
            raise ConfigError(f"rates_hz: expected two rates in 0.1..1000 Hz, got {rates_hz!r}")
        self.rates_hz = (float(rates_hz[0]), float(rates_hz[1]))
        self.realtime = bool(realtime)
        self.seed = int(seed)
        self.profile_csv = Path(profile_csv) if profile_csv else None
        self.profile_from_open = bool(profile_from_open)
        if self.profile_from_open and self.profile_csv is None:
            raise ConfigError("profile_from_open needs a profile_csv")
        self.truth_log = Path(truth_log) if truth_log else None
        self.elf = Path(elf) if elf else DEFAULT_ELF
        self.binary = Path(binary) if binary else DEFAULT_BINARY
        self.duration_s = duration_s
        self.port_link = port_link
        self.hold = bool(hold)
        if micros_start_us is not None and not 0 <= int(micros_start_us) < 2 ** 32:
            raise ConfigError(f"micros_start_us: expected 0..2**32-1, got {micros_start_us!r}")
        self.micros_start_us = micros_start_us
        self.start_timeout_s = start_timeout_s
        self.faults = {}
        for chip, kind in (faults or {}).items():
            self._check_chip(chip)
            self._check_fault(kind)
            self.faults[int(chip)] = kind
        self.vcc_v = self._check_vcc(vcc_v)
        self.clear_mcusr = bool(clear_mcusr)
        self.eeprom = Path(eeprom) if eeprom else None
        self.port: str | None = None
        self.control_path: str | None = None
        """The harness's control socket once started (several clients may connect; docs/simulator.md)."""
        self.final_stats: dict | None = None
        self._proc: subprocess.Popen | None = None
        self._tmp: tempfile.TemporaryDirectory | None = None
        self._sock: socket.socket | None = None
        self._sock_buf = b""
        self._lock = threading.Lock()
        self._stdout_lines: list[str] = []
        self._stderr_lines: list[str] = []

    # -- lifecycle ---------------------------------------------------------------------------------
    def _check_files(self):
        if not self.binary.is_file() or not os.access(self.binary, os.X_OK):
            raise ConfigError(f"simulated Uno harness {self.binary} is missing: build it with "
                              f"`make -C hil_tests/simuno` (or run tools/bootstrap.sh)")
        if not self.elf.is_file():
            raise ConfigError(f"firmware ELF {self.elf} is missing: build it with tools/build_firmware.sh "
                              f"(or run tools/bootstrap.sh)")
        if self.profile_csv and not self.profile_csv.is_file():
            raise ConfigError(f"load profile {self.profile_csv} does not exist "
                              f"(expected a CSV t_s,tangential_n,radial_n)")

    def start(self) -> "SimulatedSensor":
        """Spawn the harness and wait for its ready line (raises LinkError if it does not come)."""
        if self._proc:
            return self
        self._check_files()
        self._tmp = tempfile.TemporaryDirectory(prefix="alfs-simuno-")
        control = os.path.join(self._tmp.name, "control.sock")
        cmd = [str(self.binary), "--elf", str(self.elf), "--control", control,
               "--rates-hz", f"{self.rates_hz[0]!r},{self.rates_hz[1]!r}", "--seed", str(self.seed),
               "--stats-out", os.path.join(self._tmp.name, "stats.json"), *self.model.cli_args()]
        if self.realtime:
            cmd.append("--realtime")
        if self.profile_csv:
            cmd += ["--profile", str(self.profile_csv)]
        if self.profile_from_open:
            cmd.append("--profile-from-open")
        if self.truth_log:
            cmd += ["--truth-log", str(self.truth_log)]
        if self.duration_s:
            cmd += ["--duration-s", repr(float(self.duration_s))]
        if self.port_link:
            cmd += ["--pty-link", str(self.port_link)]
        if self.hold:
            cmd.append("--hold")
        if self.micros_start_us:
            cmd += ["--micros-start-us", str(int(self.micros_start_us))]
        for chip, kind in sorted(self.faults.items()):
            cmd += ["--fault", f"{chip}:{kind}"]
        cmd += ["--vcc-v", repr(self.vcc_v)]
        if self.clear_mcusr:
            cmd.append("--clear-mcusr")
        if self.eeprom:
            cmd += ["--eeprom", str(self.eeprom)]
        log.debug("starting %s", " ".join(cmd))
        self._proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                      bufsize=1, start_new_session=True)
        _live.add(self)
        ready = threading.Event()
        threading.Thread(target=self._read_stdout, args=(ready,), daemon=True).start()
        err_reader = threading.Thread(target=self._read_stderr, daemon=True)
        err_reader.start()
        if not ready.wait(self.start_timeout_s) or self.port is None:
            proc = self._proc
            try:
                rc = proc.wait(2.0)
            except subprocess.TimeoutExpired:
                rc = None
            err_reader.join(2.0)
            err = "".join(self._stderr_lines).strip()
            self.stop()
            if rc == 2:     # the harness's exit code for bad arguments or files
                raise ConfigError(err or f"simulated Uno {self.binary} refused its arguments")
            raise LinkError(f"simulated Uno {self.binary} did not start within {self.start_timeout_s} s"
                            + (f" (exit code {rc})" if rc is not None else "") + (f": {err}" if err else ""))
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(10.0)
        self._sock.connect(control)
        self.control_path = control
        log.info("simulated Uno on %s (firmware %s)", self.port, self.elf)
        return self

    def _read_stdout(self, ready: threading.Event):
        for line in self._proc.stdout:
            self._stdout_lines.append(line)
            if line.startswith("SIMUNO READY "):
                fields = dict(f.split("=", 1) for f in line.split()[2:] if "=" in f)
                self.port = fields.get("pty")
                ready.set()
            elif line.startswith("SIMUNO STATS "):
                try:
                    self.final_stats = json.loads(line[len("SIMUNO STATS "):])
                except ValueError:
                    log.warning("unreadable final stats line from the harness: %r", line)
        ready.set()

    def _read_stderr(self):
        for line in self._proc.stderr:
            self._stderr_lines.append(line)
            log.debug("simuno: %s", line.rstrip())

    def stop(self, timeout_s: float = 10.0) -> dict | None:
        """End the harness (quit, then SIGTERM, then SIGKILL); returns its final stats dict."""
        proc = self._proc
        if proc is None:
            return self.final_stats
        try:
            if proc.poll() is None and self._sock is not None:
                try:
                    self._command("quit")
                except (OSError, LinkError):
                    pass
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.terminate()
                try:
                    proc.wait(3)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
        finally:
            if self._sock is not None:
                self._sock.close()
                self._sock = None
            self._proc = None
            self.control_path = None
            _live.discard(self)
            if self.final_stats is None and self._tmp is not None:
                path = Path(self._tmp.name) / "stats.json"
                if path.is_file():
                    try:
                        self.final_stats = json.loads(path.read_text())
                    except ValueError:
                        pass
            if self._tmp is not None:
                self._tmp.cleanup()
                self._tmp = None
        return self.final_stats

    def __enter__(self) -> "SimulatedSensor":
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    @property
    def stderr_text(self) -> str:
        """What the harness wrote on stderr so far."""
        return "".join(self._stderr_lines)

    # -- control channel ---------------------------------------------------------------------------
    def _command(self, line: str) -> str:
        if self._sock is None:
            raise LinkError("simulated Uno is not running (call start() or use it as a context manager)")
        with self._lock:
            try:
                self._sock.sendall(line.encode() + b"\n")
                while b"\n" not in self._sock_buf:
                    chunk = self._sock.recv(65536)
                    if not chunk:
                        raise LinkError(f"simulated Uno closed its control socket (command {line!r}); "
                                        f"stderr: {self.stderr_text.strip()}")
                    self._sock_buf += chunk
            except socket.timeout as exc:
                raise LinkError(f"simulated Uno did not answer {line!r} within 10 s") from exc
            reply, self._sock_buf = self._sock_buf.split(b"\n", 1)
        text = reply.decode()
        if text.startswith("error"):
            raise ConfigError(f"simulated Uno refused {line!r}: {text}")
        return text

    def release(self) -> int:
        """Let a board started with ``hold=True`` out of reset, or resume after `pause`; returns t_us."""
        return self._t_us(self._command("run"))

    def pause(self) -> int:
        """Freeze the simulation (the pty and the control socket stay up: read what was sent, then
        `release` or `stop`); returns the simulated time in us."""
        return self._t_us(self._command("pause"))

    def open_serial(self, timeout_s: float = 1.0):
        """Open the simulated UART with pyserial (57600 baud, exclusively: pty numbers are reused
        machine-wide, and a program that still reopens a vanished pty by its old name must get
        "in use" rather than our bytes), then release the board if held."""
        import serial
        ser = serial.serial_for_url(self.port, baudrate=57600, timeout=timeout_s, exclusive=True)
        if self.hold:
            self.release()
        return ser

    @staticmethod
    def _t_us(reply: str) -> int:
        return int(dict(f.split("=", 1) for f in reply.split()[1:])["t_us"])

    def set_force(self, tangential_n: float, radial_n: float) -> int:
        """Apply forces (N) at once (within 1 ms of simulated time); returns the simulated time in us."""
        return self._t_us(self._command(f"force {float(tangential_n)!r} {float(radial_n)!r}"))

    def set_dead(self, chip: int, dead: bool) -> int:
        """A dead chip stops converting (DOUT stays high); revived, it powers up and settles."""
        self._check_chip(chip)
        return self._t_us(self._command(f"dead {chip} {1 if dead else 0}"))

    def set_fault(self, chip: int, kind: str) -> int:
        """Put a board fault on a chip (docs/simulator.md): ``"dout_low"`` / ``"dout_high"`` (DOUT shorted
        to GND / VCC), ``"unpowered"`` (the chip's supply wire open), ``"unplugged"`` (its cable off:
        DOUT floating), ``"none"`` (repaired; after unpowered/unplugged the chip powers up and settles)."""
        self._check_chip(chip)
        self._check_fault(kind)
        return self._t_us(self._command(f"fault {chip} {kind}"))

    def set_vcc(self, volts: float) -> int:
        """Set the supply voltage (AVCC) the firmware measures, 1.8..5.5 V; returns the simulated time."""
        return self._t_us(self._command(f"vcc {self._check_vcc(volts)!r}"))

    def stall(self, ms: float) -> int:
        """Hang the firmware's main loop for `ms` ms of simulated time (interrupts still served), as a
        firmware bug would; ended early by a reset (the watchdog's). Returns the simulated time."""
        if not 0 < float(ms) <= 60000:
            raise ConfigError(f"stall: expected 0 < ms <= 60000, got {ms!r}")
        return self._t_us(self._command(f"stall {float(ms)!r}"))

    def set_rate(self, chip: int, rate_hz: float) -> int:
        """Change a chip's conversion rate from its next conversion on."""
        self._check_chip(chip)
        return self._t_us(self._command(f"rate {chip} {float(rate_hz)!r}"))

    def set_link(self, up: bool) -> int:
        """Drop (False) or restore (True) the serial link, as a Bluetooth link drops: down, the pty
        is closed (the host's reads fail, the `port_link` symlink goes away) and what the firmware
        sends is lost; up, a new pty (new `port`) and the symlink again. Returns the simulated time."""
        reply = self._command(f"link {1 if up else 0}")
        fields = dict(f.split("=", 1) for f in reply.split()[1:])
        if up:
            self.port = fields["pty"]
        return int(fields["t_us"])

    def sim_time_us(self) -> int:
        """Simulated time since reset, us."""
        return self._t_us(self._command("time"))

    def stats(self) -> dict:
        """Harness counters (docs/simulator.md): per chip samples produced, worst SCK high, straddled
        reads, power-downs...; busy/sleep/total cycles; UART bytes."""
        return json.loads(self._command("stats"))

    def wait_sim_time_us(self, t_us: int, timeout_s: float = 120.0, poll_s: float = 0.02) -> int:
        """Block until the simulated time reaches t_us; returns it."""
        deadline = time.monotonic() + timeout_s
        while True:
            now = self.sim_time_us()
            if now >= t_us:
                return now
            if time.monotonic() > deadline:
                raise LinkError(f"simulated time stuck at {now} us, waited for {t_us} us")
            time.sleep(poll_s)

    @staticmethod
    def _check_chip(chip):
        if chip not in (0, 1):
            raise ConfigError(f"chip: expected 0 (tangential) or 1 (radial), got {chip!r}")

    @staticmethod
    def _check_fault(kind):
        if kind not in CHIP_FAULTS:
            raise ConfigError(f"fault: expected one of {', '.join(CHIP_FAULTS)}, got {kind!r}")

    @staticmethod
    def _check_vcc(volts):
        v = float(volts)
        if not 1.8 <= v <= 5.5:
            raise ConfigError(f"vcc_v: expected a supply voltage in 1.8..5.5 V, got {volts!r}")
        return v
