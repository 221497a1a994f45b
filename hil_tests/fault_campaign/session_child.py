"""The host program of a campaign run: the real ``alfs session`` CLI in its own process, with three taps.

    python session_child.py --side-log PATH --ctl-fd N -- session --session F --record R.h5 --plain ...

Everything runs as `alfs session` runs it (`alfs.cli.main`): the devices are opened from the session file, the
startup checks run, the view prints its plain lines on stdout (what the operator sees when stdout is not a
terminal), the operator's keys come on stdin one per line (``a``, ``space``, ``q``). The taps, for the
campaign's bookkeeping only, change nothing the session does:

- every frame the sensor link hands to the session (`SensorLink.read`) is written to the side log (one line
  each, written at once, so that it survives kill -9): "what reached the host";
- the fault injector of ``--fault-plan`` is one the parent fills while the session runs (commands on the
  control fd, JSON lines ``{"inject": POINT, "value": V, "duration_s": D}``); each injection's first firing is
  written to the side log with its time (the onset of a host fault);
- ``{"state": 1}`` on the control fd writes the governor's state and the view's fault line to the side log.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time


class SideLog:
    def __init__(self, path):
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        self.lock = threading.Lock()

    def write(self, **rec):
        line = (json.dumps(rec, separators=(",", ":")) + "\n").encode()
        with self.lock:
            os.write(self.fd, line)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--side-log", required=True)
    ap.add_argument("--ctl-fd", type=int, required=True)
    ap.add_argument("alfs_args", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    side = SideLog(args.side_log)
    alfs_args = args.alfs_args[1:] if args.alfs_args[:1] == ["--"] else args.alfs_args

    import alfs.link
    import alfs.session.faults as faults
    import alfs.session.runner as runner
    from alfs.protocol.frames import IdentifyFrame, SampleFrame

    injector = faults.FaultInjector([])
    faults.FaultInjector.load = classmethod(lambda cls, path: injector)
    original_check = injector.check

    def check(point, t_host_s):
        inj = original_check(point, t_host_s)
        if inj is not None and inj.fired == 1:
            side.write(ev="fired", point=point, t=t_host_s, id=getattr(inj, "campaign_id", None))
        return inj
    injector.check = check

    class TapLink(alfs.link.SensorLink):
        def open(self):
            out = super().open()
            side.write(ev="link_open", t=time.monotonic())
            return out

        def read(self, timeout_s=None):
            rx = super().read(timeout_s)
            if rx is not None:
                f = rx.frame
                if isinstance(f, SampleFrame):
                    side.write(ev="f", c=f.chip, q=f.seq, v=f.value, fl=f.flags, u=rx.t_device_us, rx=rx.rx_host_s)
                elif isinstance(f, IdentifyFrame):
                    side.write(ev="identify", rx=rx.rx_host_s, board=f.board_id)
                else:
                    side.write(ev="other", kind=type(f).__name__, rx=rx.rx_host_s)
            return rx
    alfs.link.SensorLink = TapLink

    sessions = []
    original_start = runner.LiveSession.start

    def start(self):
        sessions.append(self)
        out = original_start(self)
        side.write(ev="session_start", t=self.t_start_s)
        return out
    runner.LiveSession.start = start

    def control():
        with os.fdopen(args.ctl_fd, "r", buffering=1) as fh:
            for line in fh:
                try:
                    cmd = json.loads(line)
                except ValueError:
                    continue
                if "inject" in cmd:
                    t = time.monotonic()
                    inj = faults.Injection(cmd["inject"], at_s=max(0.0, t - (injector.t0_s or t)),
                                           duration_s=float(cmd.get("duration_s", 0.0)),
                                           value=float(cmd.get("value", float("nan"))),
                                           message=f"fault campaign: {cmd.get('name', cmd['inject'])}")
                    inj.campaign_id = cmd.get("id")
                    injector.add(inj)
                    side.write(ev="inject_added", point=cmd["inject"], t=t, id=cmd.get("id"))
                elif "state" in cmd:
                    s = sessions[-1] if sessions else None
                    side.write(ev="state", t=time.monotonic(), id=cmd.get("id"),
                               state=s.state if s is not None and s.governor is not None else "",
                               fault=(s.loop.last_fault if s is not None and s.loop is not None else ""))
    threading.Thread(target=control, name="campaign-control", daemon=True).start()

    from alfs.cli import main as alfs_main
    rc = alfs_main(alfs_args)
    side.write(ev="exit", rc=rc, t=time.monotonic())
    sys.stdout.flush()
    return rc


if __name__ == "__main__":
    sys.exit(main())
