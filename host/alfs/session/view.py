"""The operator's view of a live session and the keys.

On a terminal: a `rich` live screen (redrawn in place, ~10 Hz), not scrolling lines:

    ALFS-FES session  ARMED  12.3 s   recording session.h5
    link /dev/rfcomm0  tangential 80.0 Hz  radial 93.4 Hz  EMG 2000 Hz x 6  frames 2011  decoder errors 0
    force  tangential  31.2 N  ▁▂▅█▇▃▁   radial 22.0 N  ▁▃▆█▆▂▁        moment 8.4 N m
    phase  [=========|..........]  41 %  period 0.80 s  confidence 1.00  rhythm
    ch muscle  intensity / cap             EMG envelope (MVC)
     1 AD      ████████░░░░  21 / 45 mA    ▆ 0.31
    fault  -
    keys   a arm   space pause/resume   r re-tare   q stop

Elsewhere (a pipe, a log): one plain line per second (`plain_line`), and while a fault is latched a second
line with its whole message ("FAULT [kind] what happened ... What to do: ..."). Keys come from the terminal
(single key presses, no Enter) or, when stdin is not a terminal, one per line ("a", "space" or " ", "q",
"r"), so a test or a script can drive a session through a pipe. The end of the key input is reported
(`INPUT_END`): what it means for a session is `alfs.session.operator.run_operator`'s decision.
"""
from __future__ import annotations

import logging
import math
import os
import queue
import sys
import threading
import time

SPARK = "▁▂▃▄▅▆▇█"


def sparkline(values, lo=None, hi=None, width: int = 24) -> str:
    v = [x for x in values if x is not None and math.isfinite(x)][-width:]
    if not v:
        return ""
    lo = min(v) if lo is None else lo
    hi = max(v) if hi is None else hi
    span = hi - lo if hi > lo else 1.0
    return "".join(SPARK[min(7, max(0, int((x - lo) / span * 7.999)))] for x in v)


def bar(frac: float, width: int = 16, fill: str = "█", empty: str = "░") -> str:
    if not math.isfinite(frac):
        return "?" * width
    n = int(round(max(0.0, min(1.0, frac)) * width))
    return fill * n + empty * (width - n)


def view_model(session, now_s: float) -> dict:
    """Everything the view shows, as plain data (read from the session's objects; no locks held long)."""
    loop = session.loop
    vm = {"state": session.state.upper(), "elapsed_s": now_s - session.t_start_s if session.t_start_s else 0.0,
          "path": str(session.record_path), "port": getattr(session.link, "port", "?")}
    st = loop.stats if loop is not None else None
    snap = loop.snapshot if loop is not None else {}
    d = snap.get("decision")
    vm["frames"] = st.frames if st else 0
    vm["samples"] = list(st.samples) if st else [0, 0]
    vm["emg_chunks"] = st.emg_chunks if st else 0
    from alfs.session.runner import decoder_errors
    vm["decoder_errors"] = max(0, decoder_errors(session.link) - getattr(session, "decoder_errors_at_start", 0))
    vm["rates_hz"] = list(session.rates_hz()) if hasattr(session, "rates_hz") else [float("nan")] * 3
    trace = list(loop.trace) if loop is not None else []
    vm["trace_t"] = [x[1] for x in trace]
    vm["trace_r"] = [x[2] for x in trace]
    vm["decision"] = d
    vm["fault"] = loop.last_fault if loop is not None else ""
    chans = []
    gov = session.governor
    caps = gov.caps if gov is not None else {}
    cmd = loop.last_command if loop is not None else None
    emg = session.pipeline.emg_state if session.pipeline is not None else None
    emg_map = session.pipeline.emg_muscles if session.pipeline is not None else {}
    unit = session.profile.unit if session.profile is not None else "mA"
    if session.state == "closed":
        cmd = None                  # stopped: zero was sent; the last command is no longer what the device does
    for i, c in enumerate(session.profile.channels):
        gov_v = cmd.governed_values[i] if cmd is not None and session.profile.modulation == "current" else (
            cmd.governed[i].pulse_width_us if cmd is not None else 0.0)
        req_v = cmd.requested[i] if cmd is not None else 0.0
        ch_emg = emg_map.get(c.muscle)
        env = float(emg.activation[ch_emg]) if (emg is not None and ch_emg is not None) else float("nan")
        flat = bool(emg.flat[ch_emg]) if (emg is not None and ch_emg is not None) else False
        chans.append({"channel": c.channel, "muscle": c.muscle, "governed": gov_v, "requested": req_v,
                      "cap": caps.get(c.channel, (c.range_(session.profile.modulation)[1], ""))[0], "unit": unit,
                      "emg": env, "flat": flat})
    vm["channels"] = chans
    vm["countdown"] = getattr(session, "countdown_text", "")
    sup = getattr(session, "supply", None)
    vm["supply"] = (f"supply {sup.vcc_mv / 1000:.2f} V {sup.level.upper()}" if sup is not None and sup.level != "ok"
                    else "")
    refusals = session.arm_refusals() if hasattr(session, "arm_refusals") and gov is not None else []
    vm["arming"] = ("ARMING REFUSED: " + "; ".join(r.split(":")[0] for r in refusals)) if refusals else ""
    return vm


def plain_line(vm: dict) -> str:
    d = vm["decision"]
    parts = [f"t={vm['elapsed_s']:6.1f}s", vm["state"], f"frames={vm['frames']}"]
    r = vm["rates_hz"]
    parts.append(f"rates={_f(r[0])}/{_f(r[1])}Hz")
    if d is not None:
        parts.append(f"Ft={_f(d.tangential_n)}N Fr={_f(d.radial_n)}N")
        parts.append(f"phase={_f(d.phase_pct, '{:.0f}')}% conf={d.confidence:.2f} {d.phase_state}")
    chans = " ".join(f"{c['muscle']}={c['governed']:.0f}" for c in vm["channels"])
    parts.append(f"{vm['channels'][0]['unit'] if vm['channels'] else ''}: {chans}")
    if vm["emg_chunks"]:
        parts.append("emg=" + ",".join(_f(c["emg"], "{:.2f}") for c in vm["channels"]))
    if vm["fault"]:
        parts.append("fault: next line")
    if vm.get("supply"):
        parts.append(vm["supply"])
    if vm.get("arming"):
        parts.append(vm["arming"][:120])
    if vm.get("countdown"):
        parts.append(vm["countdown"])
    line = " | ".join(parts)
    if vm["fault"]:
        # the fault on its own line, in full: what happened, this occurrence and "What to do: ..." (cut at 120
        # characters on the status line, the operator never read what to do)
        line += "\nFAULT " + vm["fault"]
    return line


def _f(v, spec="{:.1f}"):
    return "-" if v is None or not math.isfinite(v) else spec.format(v)


def render(vm: dict):
    """The rich renderable of the live screen: one styled Text (a Table costs ~3x more to lay out, and the
    view is redrawn 5 times a second in the session's process)."""
    from rich.text import Text

    state_style = {"ARMED": "bold green", "PAUSED": "bold yellow", "FAULT": "bold white on red",
                   "DISARMED": "bold cyan"}.get(vm["state"], "bold")
    t = Text()
    t.append("ALFS-FES session  ", style="bold")
    t.append(f" {vm['state']} ", style=state_style)
    t.append(f"  {vm['elapsed_s']:6.1f} s   recording {vm['path']}")
    if vm.get("countdown"):
        t.append(f"   {vm['countdown']}", style="bold magenta")
    r = vm["rates_hz"]
    t.append(f"\nlink {vm['port']}  tangential {_f(r[0])} Hz  radial {_f(r[1])} Hz  EMG {_f(r[2], '{:.0f}')} Hz"
             f"  frames {vm['frames']}  decoder errors {vm['decoder_errors']}\n")
    d = vm["decision"]
    if d is not None:
        t.append(f"force  tangential {_f(d.tangential_n):>6} N {sparkline(vm['trace_t'], 0.0):24s}  radial "
                 f"{_f(d.radial_n):>6} N {sparkline(vm['trace_r'], 0.0):24s}  moment {_f(d.moment_nm)} N m\n")
        ph = d.phase_pct
        pos = int(ph / 100 * 40) if math.isfinite(ph) else -1
        track = "".join("|" if k == pos else ("=" if k < pos else ".") for k in range(40))
        t.append(f"phase  [{track}] {_f(ph, '{:3.0f}')} %  period {_f(d.period_s, '{:.2f}')} s  confidence "
                 f"{d.confidence:.2f}  {d.phase_state}" + (f"  ({d.gated})" if d.gated else "") + "\n")
    else:
        t.append("force  (waiting for samples)\nphase  -\n")
    t.append("ch muscle  intensity / cap                    EMG (MVC)\n", style="bold")
    for c in vm["channels"]:
        frac = c["governed"] / c["cap"] if c["cap"] else 0.0
        emg = "-" if not math.isfinite(c["emg"]) else f"{SPARK[min(7, int(c['emg'] * 7.999))]} {c['emg']:.2f}"
        t.append(f"{c['channel']:2d} {c['muscle']:6s} ")
        t.append(bar(frac), style="green" if frac < 0.9 else "yellow")
        t.append(f" {c['governed']:5.1f} / {c['cap']:3.0f} {c['unit']:3s}   {emg}")
        if c["flat"]:
            t.append(" FLAT", style="bold red")
        t.append("\n")
    t.append("fault  " + (vm["fault"] or "-") + "\n", style="bold red" if vm["fault"] else "")
    if vm.get("supply") or vm.get("arming"):
        t.append("  ".join(x for x in (vm.get("supply"), vm.get("arming")) if x) + "\n", style="bold yellow")
    t.append("keys   a arm   space pause/resume   r re-tare   q stop (zero first, then the recording is closed)",
             style="dim")
    return t


class Screen:
    """The live screen on a terminal, plain lines otherwise (module docstring)."""

    def __init__(self, stream=None, live: bool | None = None, line_interval_s: float = 1.0):
        self.stream = stream or sys.stdout
        self.live = self.stream.isatty() if live is None else bool(live)
        self.line_interval_s = line_interval_s
        self._live = None
        self._last = -math.inf
        self._moved = []               # (handler, its stream) of log handlers routed through the live screen
        self._redraw = False

    def __enter__(self):
        if self.live:
            from rich.console import Console
            from rich.live import Live
            before = sys.stderr
            self._live = Live(console=Console(file=self.stream), auto_refresh=False, transient=False)
            self._live.__enter__()
            # Log lines written straight to the terminal move the cursor under the live screen, which then
            # redraws one header lower each time ("stacked" headers): while it is live, the root logger's
            # terminal handlers write through rich's stderr proxy (printed above the screen).
            if sys.stderr is not before:
                for h in logging.getLogger().handlers:
                    if isinstance(h, logging.StreamHandler) and h.stream in (before, sys.__stderr__):
                        self._moved.append((h, h.stream))
                        h.setStream(sys.stderr)
        return self

    def __exit__(self, *exc):
        for h, stream in self._moved:
            h.setStream(stream)
        self._moved = []
        if self._live is not None:
            self._live.__exit__(*exc)
            self._live = None

    def resumed(self) -> None:
        """After `fg` (SIGCONT; called from the signal handler): the shell wrote on the terminal while the
        process was stopped, so the next update clears it and draws the screen anew."""
        self._redraw = True

    def update(self, vm: dict, force: bool = False) -> None:
        now = time.monotonic()
        if self._live is not None:
            if self._redraw:
                self._redraw = False
                self._live.console.clear()
            self._live.update(render(vm), refresh=True)
        elif force or now - self._last >= self.line_interval_s:
            self._last = now
            self.stream.write(plain_line(vm) + "\n")
            self.stream.flush()

    def message(self, text: str) -> None:
        if self._live is not None:
            self._live.console.print(text)
        else:
            self.stream.write(text + "\n")
            self.stream.flush()


KEY_NAMES = {"a": "arm", " ": "pause", "space": "pause", "p": "pause", "q": "stop", "\x03": "stop",
             "\x04": "stop", "r": "retare"}

INPUT_END = "input_end"
"""What `KeyReader.get` returns once, when the key input ended (EOF, a read error, a hang-up): the
operator's stop key is gone. `alfs.session.operator.run_operator` decides what that means."""


class KeyReader:
    """Operator keys on a queue: single key presses from a terminal (cbreak mode, restored at exit and
    while the process is suspended by Ctrl-Z, set again after `fg`), or one key per line from a pipe
    ("a", "space", "q", "r"; a line "wait 2.5" waits 2.5 s before the next key, for scripts).

    The end of the input (EOF on a pipe whose writer closed it or died, EOF or an error on the terminal
    after a hang-up) is reported: `get` returns `INPUT_END` once, after every key read before it, and
    `end_reason` says what happened. A stdin that cannot be read at all (none, or closed) ends at once
    the same way: `had_input` tells the two apart."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stdin
        self.keys: queue.Queue = queue.Queue()
        self._thread = None
        self._old = None
        self._fd = None
        self._prev_tstp = None
        self._prev_cont = None
        self.ended = threading.Event()
        self.end_reason = ""
        self.had_input = False
        self.on_resume = None          # callable after SIGCONT (`fg`): the screen redraws (Screen.resumed)
        self.on_stop = None            # callable(): run in the reader thread the moment the stop key is read

    def __enter__(self):
        try:
            tty = self.stream.isatty()
        except (AttributeError, ValueError):
            tty = False
        if tty:
            import termios
            import tty as tty_mod
            fd = self.stream.fileno()
            self._fd = fd
            self._old = termios.tcgetattr(fd)
            tty_mod.setcbreak(fd)
            self._install_job_control()
            target = self._read_tty
        else:
            target = self._read_lines
        self._thread = threading.Thread(target=target, name="session-keys", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._remove_job_control()
        if self._old is not None:
            import termios
            try:
                termios.tcsetattr(self._fd, termios.TCSADRAIN, self._old)
            except (OSError, ValueError):      # the terminal is gone (hang-up): nothing to restore
                pass
            self._old = None

    # -- Ctrl-Z and fg on a terminal -------------------------------------------------------------------------
    def _install_job_control(self):
        """SIGTSTP: the terminal back to its own mode, then the previous handler (the governor's zeroes the
        stimulator and suspends); SIGCONT: cbreak again, so that single keys work after `fg` without Enter."""
        import signal
        if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "SIGTSTP"):
            return
        self._prev_tstp = signal.getsignal(signal.SIGTSTP)
        self._prev_cont = signal.getsignal(signal.SIGCONT)
        signal.signal(signal.SIGTSTP, self._on_tstp)
        signal.signal(signal.SIGCONT, self._on_cont)

    def _remove_job_control(self):
        import signal
        if self._prev_tstp is not None:
            signal.signal(signal.SIGTSTP, self._prev_tstp)
            signal.signal(signal.SIGCONT, self._prev_cont)
            self._prev_tstp = self._prev_cont = None

    def _on_tstp(self, signum, frame):
        import signal
        import termios
        if self._old is not None:
            try:
                termios.tcsetattr(self._fd, termios.TCSADRAIN, self._old)
            except (OSError, ValueError):
                pass
        prev = self._prev_tstp
        if callable(prev):
            prev(signum, frame)
        elif prev != signal.SIG_IGN:
            from alfs.stim.governor import suspend_process
            suspend_process()
        self._cbreak_again()

    def _on_cont(self, signum, frame):
        self._cbreak_again()
        if self.on_resume is not None:
            self.on_resume()
        if callable(self._prev_cont):
            self._prev_cont(signum, frame)

    def _cbreak_again(self):
        if self._old is None:
            return
        import tty as tty_mod
        try:
            tty_mod.setcbreak(self._fd)
        except (OSError, ValueError):
            pass

    # -- readers ---------------------------------------------------------------------------------------------
    def _end(self, reason: str) -> None:
        if self.ended.is_set():
            return
        self.end_reason = reason
        self.ended.set()
        self.keys.put(INPUT_END)

    def _read_tty(self):
        try:
            fd = self.stream.fileno()
        except (OSError, ValueError) as exc:
            self._end(f"the terminal cannot be read ({exc})")
            return
        while True:
            try:
                ch = os.read(fd, 1).decode(errors="ignore")
            except InterruptedError:
                continue
            except OSError as exc:
                self._end(f"the terminal is gone ({exc.strerror or exc}: hung up or closed)")
                return
            if not ch:
                self._end("the terminal closed (end of input)")
                return
            self.had_input = True
            name = KEY_NAMES.get(ch.lower())
            if name:
                self._key(name)

    def _read_lines(self):
        try:
            self._lines()
        except (OSError, ValueError, AttributeError) as exc:     # no usable stdin (a daemon, pytest)
            import logging
            logging.getLogger(__name__).info("no operator keys from stdin: %s", exc)
            self._end(f"stdin cannot be read ({exc})" if not self.had_input else f"reading stdin failed ({exc})")
            return
        self._end("stdin closed: the program or pipe sending the keys ended" if self.stream is not None
                  else "no stdin")

    def _lines(self):
        if self.stream is None:
            return
        for line in self.stream:
            self.had_input = True
            word = line.rstrip("\n")
            if word.strip().startswith("wait"):
                try:
                    time.sleep(float(word.split()[1]))
                except (IndexError, ValueError):
                    pass
                continue
            name = KEY_NAMES.get(word if word == " " else word.strip().lower())
            if name:
                self._key(name)

    def _key(self, name: str) -> None:
        """A key read: the stop key first goes straight to `on_stop` (zero at once, from this thread: the
        operator's loop may be drawing the screen), then every key is queued for `get`/`wait`."""
        if name == "stop" and self.on_stop is not None:
            try:
                self.on_stop()
            except Exception:
                logging.getLogger(__name__).exception("the stop key's immediate stop failed (the operator's loop "
                                                      "stops the session when it reads the key)")
        self.keys.put(name)

    def get(self):
        try:
            return self.keys.get_nowait()
        except queue.Empty:
            return None

    def wait(self, timeout_s: float):
        """The next key, waiting up to `timeout_s` for it (None if none came): the operator's loop sleeps here,
        so it wakes the moment a key is read rather than at its next period."""
        try:
            return self.keys.get(timeout=max(0.0, float(timeout_s)))
        except queue.Empty:
            return None
