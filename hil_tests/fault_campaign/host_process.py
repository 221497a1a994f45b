"""The host program of a campaign run as a process: `alfs session` (through session_child.py) on a rig.

`HostProcess.start()` launches it with the rig's session file, releases the simulated board once the host has
opened its port, and waits for the session to start; then `key()` types an operator key, `inject()` arms a
host-side fault injection, `state()` asks for the governor's state, `signal()` sends SIGTERM / SIGKILL.
`lines` keeps what the session printed (the operator's screen in plain mode) with arrival times; `side`
the taps' records (frames that reached the host, injection firings, states).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


class HostProcess:
    def __init__(self, rig, record_path: Path, folder: Path, env: dict | None = None):
        self.rig = rig
        self.record_path = Path(record_path).resolve()      # absolute: the child runs in `folder`
        self.folder = Path(folder).resolve()
        self.side_path = self.folder / "side.jsonl"
        self.env = env
        self.proc = None
        self.lines: list[tuple[float, str]] = []
        self.err_lines: list[str] = []
        self._side_pos = 0
        self._side_buf = b""
        self.side: list[dict] = []
        self.frames: list[dict] = []
        self._ctl_w = None
        self._ids = 0
        self.t_session_start = None

    # -- start / end ---------------------------------------------------------------------------------------
    def start(self, timeout_s: float = 60.0) -> "HostProcess":
        session_file = self.rig.session_file()
        plan = self.folder / "plan.toml"
        plan.write_text("# filled live by the fault campaign (session_child.py)\n")
        r, w = os.pipe()
        env = dict(os.environ)
        env.update(self.env or {})
        src = str(Path(__file__).resolve().parents[2] / "host")
        env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        cmd = [sys.executable, str(HERE / "session_child.py"), "--side-log", str(self.side_path),
               "--ctl-fd", str(r), "--", "session", "--session", str(session_file),
               "--record", str(self.record_path), "--plain", "--fault-plan", str(plan)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, bufsize=1, pass_fds=(r,), env=env, cwd=str(self.folder),
                                     start_new_session=True)
        os.close(r)
        self._ctl_w = os.fdopen(w, "w", buffering=1)
        threading.Thread(target=self._read_out, daemon=True).start()
        threading.Thread(target=self._read_err, daemon=True).start()
        deadline = time.monotonic() + timeout_s
        released = False
        while time.monotonic() < deadline:
            self.poll_side()
            if not released and any(e["ev"] == "link_open" for e in self.side):
                self.rig.release()
                released = True
            st = next((e for e in self.side if e["ev"] == "session_start"), None)
            if st is not None:
                self.t_session_start = st["t"]
                self.rig.start_pushes()
                return self
            if self.proc.poll() is not None:
                break
            time.sleep(0.01)
        raise RuntimeError(f"the session did not start (rc {self.proc.poll()}): "
                           f"{''.join(self.err_lines[-30:])}{[x for _, x in self.lines[-10:]]}")

    def _read_out(self):
        for line in self.proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip("\n")))

    def _read_err(self):
        for line in self.proc.stderr:
            self.err_lines.append(line)

    def wait(self, timeout_s: float = 30.0) -> int | None:
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def save_screen(self):
        """What the session printed (stdout) and logged (stderr), for a person reading the run afterwards."""
        (self.folder / "screen.txt").write_text("\n".join(f"{t:.3f} {x}" for t, x in self.lines) + "\n")
        (self.folder / "stderr.txt").write_text("".join(self.err_lines))

    def kill(self):
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(10)

    # -- talking to it -------------------------------------------------------------------------------------
    def key(self, key: str) -> float:
        """Type an operator key (a line: a, space, q); returns the host time it was written."""
        t = time.monotonic()
        self.proc.stdin.write(key + "\n")
        self.proc.stdin.flush()
        return t

    def inject(self, point: str, value: float = float("nan"), duration_s: float = 0.0, name: str = "") -> int:
        self._ids += 1
        self._ctl_w.write(json.dumps({"inject": point, "value": value, "duration_s": duration_s,
                                      "name": name, "id": self._ids}) + "\n")
        return self._ids

    def fired(self, ident: int, timeout_s: float = 3.0) -> float | None:
        """Host time of the first firing of injection `ident` (its onset), None if it did not fire."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.poll_side()
            for e in self.side:
                if e["ev"] == "fired" and e.get("id") == ident:
                    return float(e["t"])
            time.sleep(0.005)
        return None

    def state(self, timeout_s: float = 2.0) -> dict:
        self._ids += 1
        ident = self._ids
        self._ctl_w.write(json.dumps({"state": 1, "id": ident}) + "\n")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.poll_side()
            for e in reversed(self.side):
                if e["ev"] == "state" and e.get("id") == ident:
                    return e
            time.sleep(0.005)
        return {"state": "?", "fault": ""}

    def signal(self, sig) -> float:
        t = time.monotonic()
        os.kill(self.proc.pid, sig)
        return t

    def poll_side(self) -> list[dict]:
        try:
            with self.side_path.open("rb") as fh:
                fh.seek(self._side_pos)
                data = fh.read()
        except FileNotFoundError:
            return self.side
        self._side_pos += len(data)
        self._side_buf += data
        *lines, self._side_buf = self._side_buf.split(b"\n")
        for line in lines:
            if line.strip():
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue
                (self.frames if rec.get("ev") == "f" else self.side).append(rec)
        return self.side

    def frames_received(self) -> list[dict]:
        """Every SAMPLE frame the link handed to the session (the tap), in order."""
        self.poll_side()
        return list(self.frames)

    def screen_after(self, t_s: float) -> list[str]:
        return [x for t, x in self.lines if t >= t_s]
