"""The operator's side of a running session: keys, the live view, the duration, the demo's auto-arm.

`run_operator` runs in the main thread (so Ctrl-C and the signal handlers land here) until `q`, Ctrl-C, a
signal, the duration, the end of the operator's key input while stimulation is armed, or the loop's death;
whatever ends it, `LiveSession.stop` runs last: zero first, then the recording is closed.
"""
from __future__ import annotations

import logging
import time

from alfs.session.view import view_model
from alfs.stim.governor import SignalExit

log = logging.getLogger(__name__)


#: How a session ended (`LiveSession.end_kind`, set by `run_operator`) and the exit code `alfs session` gives
#: for it (docs/cli.md): q or the duration 0; Ctrl-C 130; a signal 128 + its number; the operator's key input
#: ending while stimulation was armed, or the loop dying, 3 (stopped by a fault).
END_EXIT_CODES = {"operator": 0, "duration": 0, "interrupt": 130, "keys_lost": 3, "loop_ended": 3}


def run_operator(session, screen, keys=None, duration_s: float | None = None, auto_arm_s: float | None = None,
                 clock=time.monotonic, period_s: float = 0.2, before_stop=None, during=None,
                 keys_end: str = "stop"):
    """Drive `session` until it should end; returns (SessionSummary, reason).

    Parameters
    ----------
    session : alfs.session.runner.LiveSession (started)
    screen : alfs.session.view.Screen (entered)
    keys : alfs.session.view.KeyReader or None
        Its ``on_stop`` is set to `LiveSession.stop_now`: the stop key zeroes from the reader's thread the
        moment it is read; the loop waits on its queue (``wait``) between periods, so every key is handled
        when it comes, not at the next period (no busy polling: the period only paces the view).
    duration_s : float or None
        End after this long (None: until `q` or Ctrl-C).
    auto_arm_s : float or None
        The demo: arm after this countdown (shown), with the reason "demo: auto-armed after countdown"; not
        when a fault is latched by then (the auto-arm never clears a fault nobody has read).
    before_stop : callable, optional
        Called once before the stop when the session ends normally (the demo freezes its simulators there).
    during : callable(session, elapsed_s), optional
        Called every period and after every key (tests and scripted runs).
    keys_end : {"stop", "warn"}
        What the end of the key input (`alfs.session.view.INPUT_END`: the pipe closed, the terminal hung up)
        means. "stop" (`alfs session`): the operator has lost the stop key, so while stimulation is armed or
        paused it is an `operator_stop` fault (zero at once, latched, recorded) and the session ends; while
        disarmed, arming is refused from then on (an event says so) and the session runs on until its
        duration or a signal (an acquisition stays an acquisition). "warn" (`alfs demo`, whose devices are
        all simulated: nobody can be stimulated): a warning, and the demo goes on (Ctrl-C still stops it).

    `session.end_kind` is set to how it ended (`END_EXIT_CODES`), `session.end_signal` to the `SignalExit`
    of a signal (SIGTERM, SIGHUP, SIGQUIT: the governor's handlers zeroed the stimulator before it was
    raised), whose exit code `alfs session` returns after printing the summary.
    """
    from alfs.session.view import INPUT_END

    t0 = clock()
    reason = "duration reached"
    session.end_kind = "duration"
    session.end_signal = None
    armed_once = False
    if keys is not None and hasattr(keys, "on_stop") and hasattr(session, "stop_now"):
        # q zeroes from the key reader's thread the moment it is read (issue 12: within 100 ms of the press);
        # this loop then ends the session in order
        keys.on_stop = lambda: session.stop_now("operator pressed q")
    wait = getattr(keys, "wait", None)
    next_key = None
    try:
        while True:
            now = clock()
            key = next_key if next_key is not None else (keys.get() if keys is not None else None)
            next_key = None
            if key == "stop":
                reason = "operator pressed q"
                session.end_kind = "operator"
                break
            if key == INPUT_END:
                why = getattr(keys, "end_reason", "") or "the key input ended"
                if keys_end == "warn":
                    screen.message(f"warning: {why}: the q key no longer works; Ctrl-C stops")
                    session.note("warning", "keys_lost", f"{why}; the demo goes on (its devices are simulated)")
                elif session.key_input_lost(why):
                    reason = f"the operator's key input ended ({why}) while stimulation was armed"
                    session.end_kind = "keys_lost"
                    screen.message(f"STIMULATION STOPPED: the operator's key input ended ({why}): nobody can stop "
                                   f"it by key any more; the session ends")
                    break
                else:
                    screen.message(f"warning: the operator's key input ended ({why}): arming is refused from now "
                                   f"on (no stop key); the session records on until its duration or Ctrl-C")
            if key == "arm":
                try:
                    session.arm("operator pressed a")
                    armed_once = True
                    screen.message("armed by the operator")
                except Exception as exc:          # no stimulator, or not allowed now: say so, keep going
                    screen.message(f"cannot arm: {exc}")
            elif key == "pause":
                screen.message(f"stimulation {session.toggle_pause()}")
            elif key == "retare":
                try:
                    screen.message(session.request_retare())
                except Exception as exc:
                    screen.message(f"cannot re-tare: {exc}")
            if auto_arm_s is not None and not armed_once and session.governor is not None:
                left = auto_arm_s - (now - t0)
                if left <= 0:
                    armed_once = True
                    session.countdown_text = ""
                    if session.governor.faults:
                        text = "; ".join(f"{f.kind.value}: {f.detail}" for f in session.governor.faults)
                        screen.message(f"demo: NOT arming: a fault was latched before the countdown ended ({text}); "
                                       f"read it, then press a to arm")
                        session.note("warning", "auto_arm_refused", f"fault latched before the countdown ended: "
                                     f"{text}")
                    else:
                        try:
                            session.arm("demo: auto-armed after countdown")
                            screen.message("demo: stimulation armed")
                        except Exception as exc:
                            screen.message(f"demo: cannot arm: {exc}")
                else:
                    session.countdown_text = f"arming in {left:3.1f} s"
            if during is not None:
                during(session, now - t0)
            screen.update(view_model(session, now))
            if duration_s is not None and now - t0 >= duration_s:
                break
            if session.loop is not None and not session.loop.alive:
                reason = "the session loop ended"
                session.end_kind = "loop_ended"
                break
            if wait is not None:
                next_key = wait(period_s)       # wakes at once when a key is read, else after the period
            else:
                time.sleep(period_s)
    except KeyboardInterrupt:
        reason = "Ctrl-C"
        session.end_kind = "interrupt"
    except SignalExit as exc:             # SIGTERM, SIGHUP, SIGQUIT: already zeroed by the governor's handler
        reason = f"signal {exc.name}"
        session.end_kind = "signal"
        session.end_signal = exc
    except BaseException as exc:          # a bug: zero and close, then let it go on
        session.stop(f"{type(exc).__name__}: {exc}")
        raise
    if before_stop is not None and reason == "duration reached":
        try:
            before_stop()
        except Exception:
            log.exception("before_stop failed")
    summary = session.stop(reason)
    try:
        screen.update(view_model(session, clock()), force=True)
    except Exception:
        log.debug("final view update failed", exc_info=True)
    return summary, reason
