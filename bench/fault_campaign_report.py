"""Run the fault campaign repeatedly and regenerate its scenario table in docs/safety.md.

    LSLAPICFG=hil_tests/lsl_loopback.cfg .venv/bin/python bench/fault_campaign_report.py [--runs 5]
        [--from-results FILE.json ...] [--doc docs/safety.md] [--out out/fault_campaign]

Each run is the campaign's pytest suite (hil_tests/fault_campaign) on its full matrix (``ALFS_CAMPAIGN_FULL=1``:
every fault against every stimulator it applies to; the default suite runs a fast subset, each fault against one
stimulator) with ``ALFS_CAMPAIGN_RESULTS`` set, so the results JSON of every run is kept
(out/fault_campaign/run-K.json); ``--from-results`` skips the runs and aggregates files already made. Per scenario and stimulator: how it was detected (the fault code recorded and
its source), time from onset to zero current at the device (its own log) as p50 / max over the runs, the limit
of its class, the operator's message (its first sentence and the detail of the first run), and what the
recording lost. The table between the markers ``<!-- fault-campaign:begin -->`` / ``<!-- fault-campaign:end
-->`` is replaced (the rest of the file is left as it is); the same table is printed.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- fault-campaign:begin -->", "<!-- fault-campaign:end -->"


def run_campaign(k: int, out: Path) -> Path:
    path = out / f"run-{k}.json"
    env = dict(os.environ, ALFS_CAMPAIGN_RESULTS=str(path), ALFS_CAMPAIGN_FULL="1")
    env.setdefault("LSLAPICFG", str(REPO / "hil_tests" / "lsl_loopback.cfg"))
    env["LSLAPICFG"] = os.path.abspath(env["LSLAPICFG"])   # the session children run in other folders
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "hil_tests/fault_campaign"],
                       cwd=REPO, env=env, capture_output=True, text=True)
    tail = p.stdout.strip().splitlines()[-1:] if p.stdout.strip() else []
    print(f"run {k}: {time.monotonic() - t0:.0f} s, pytest exit {p.returncode}: {' '.join(tail)}", flush=True)
    if not path.exists():
        raise SystemExit(f"run {k} wrote no results ({path}); pytest said:\n{p.stdout[-3000:]}\n{p.stderr[-2000:]}")
    return path


def _ms(x):
    return "—" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.0f}"


def lost_text(r: dict) -> str:
    rec = r.get("recording") or {}
    if not rec.get("opens"):
        return "file does not open"
    if r["name"] == "host_kill9":
        t = r.get("onset_s")
        last = rec.get("last_frame_rx_in_file_s")
        if t is None or last is None:
            return "?"
        return f"KILL {max(0.0, t - last):.2f}"
    if r["name"] == "host_disk_full":
        return f"DISK {r.get('unrecorded_ms')}"
    parts = []
    if rec.get("sensor_frames_missing"):
        parts.append(f"{rec['sensor_frames_missing']} frames")
    if rec.get("device_nonzero_updates_not_in_file"):
        parts.append(f"{rec['device_nonzero_updates_not_in_file']} commands")
    if rec.get("values_not_the_boards"):
        parts.append(f"{rec['values_not_the_boards']} values not the board's")
    return ", ".join(parts) if parts else "nothing"


def _lost_summary(texts) -> list[str]:
    kills = [float(t.split()[1]) for t in texts if t.startswith("KILL ")]
    out = sorted({t for t in texts if not t.startswith(("KILL ", "DISK"))})
    if kills:
        out.append(f"the last {max(kills):.2f} s at most (≤ 1 s allowed; the file opens)")
    disk = [float(t.split()[1]) for t in texts if t.startswith("DISK ") and t.split()[1] != "None"]
    if disk:
        out.append(f"what came after the last flush that fitted; stimulation unrecorded before the zero: "
                   f"p50 {np.median(disk):.0f} / max {max(disk):.0f} ms (limit 350)")
    return out


def aggregate(files) -> list[dict]:
    by = defaultdict(list)
    order = []
    for f in files:
        doc = json.loads(Path(f).read_text())
        for r in doc["results"]:
            key = (r["name"], r["stimulator"])
            if key not in by:
                order.append(key)
            by[key].append(r)
    rows = []
    for key in order:
        rs = by[key]
        ttz = [r["time_to_zero_ms"] for r in rs if r.get("time_to_zero_ms") is not None]
        first = rs[0]
        codes = sorted({r["fault_code"] for r in rs if r.get("fault_code")})
        sources = sorted({c[2] for r in rs for c in r.get("fault_codes", []) if c[0] in codes})
        msg = first.get("message") or ""
        rows.append({
            "name": key[0], "stimulator": key[1], "title": first.get("title", key[0]), "runs": len(rs),
            "detection": first.get("detection", ""), "codes": codes, "sources": sources,
            "p50": float(np.median(ttz)) if ttz else None, "max": float(np.max(ttz)) if ttz else None,
            "n_zero": len(ttz), "limit": first.get("limit_ms"), "limit_class": first.get("limit_class"),
            "deviation": _deviation(key[0], key[1]),
            "over": sum(1 for x in ([r.get("unrecorded_ms") for r in rs if r.get("unrecorded_ms") is not None]
                                    if first.get("limit_class") == "recorder" else ttz)
                        if first.get("limit_ms") is not None
                        and x > (_deviation(key[0], key[1]) or (first["limit_ms"],))[0]),
            "never_zero": sum(1 for r in rs if r.get("onset_s") is not None and r.get("time_to_zero_ms") is None),
            "not_run": sum(1 for r in rs if r.get("errors")),
            "message": msg, "lost": _lost_summary([lost_text(r) for r in rs]),
            "other_codes": sorted({c[0] for r in rs for c in r.get("fault_codes", [])[:1]} - set(codes)),
            "recovered": [r.get("state_before_rearm") for r in rs if r.get("recovery_checked")],
        })
    return rows


def _deviation(name: str, stimulator: str):
    """The scenario's documented deviation bound (hil_tests/fault_campaign/scenarios.py DEVIATION), or None."""
    sys.path.insert(0, str(REPO / "hil_tests" / "fault_campaign"))
    try:
        import scenarios
    finally:
        sys.path.pop(0)
    return scenarios.deviation(name, stimulator)


def table(rows) -> str:
    out = ["| fault | stimulator | detection (recorded fault, source) | time to zero at the device p50 / max (ms) "
           "| limit (ms) | operator message (first run) | data lost |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        det = f"{r['detection']}: " + (", ".join(f"`{c}`" for c in r["codes"]) or
                                       (", ".join(f"`{c}` (not the expected kind)" for c in r["other_codes"])
                                        or "no fault"))
        if r["sources"]:
            det += f" ({', '.join(r['sources'])})"
        if r["limit"] is None:
            z = "— (none needed: stimulation goes on)"
        else:
            z = f"{_ms(r['p50'])} / {_ms(r['max'])}" if r["n_zero"] else "— (no zero)"
        if r["never_zero"] and r["limit"]:
            z += f"; never zero in {r['never_zero']} of {r['runs']}"
        if r["over"]:
            z += f"; **over the limit in {r['over']} of {r['n_zero']}**"
        if r["not_run"]:
            z += f"; {r['not_run']} run(s) could not run"
        msg = r["message"].replace("|", "/").replace("\n", " ")
        if len(msg) > 220:
            msg = msg[:217] + "..."
        lim = "—" if r["limit"] is None else f"{r['limit']:.0f} ({r['limit_class']})"
        if r["deviation"]:
            lim += f"; documented deviation (L19): {r['deviation'][0]:.0f}"
        if r["limit_class"] == "recorder":
            lim = f"{r['limit']:.0f} on the unrecorded stimulation (recorder)"

        out.append(f"| {r['title']} | {r['stimulator']} | {det} | {z} | {lim} | {msg or '—'} | "
                   f"{'; '.join(r['lost'])} |")
    return "\n".join(out)


def write_doc(doc: Path, text: str, n_runs: int, files) -> None:
    body = (f"{BEGIN}\n_Generated by `bench/fault_campaign_report.py` from {n_runs} run(s) of "
            f"`hil_tests/fault_campaign` (full matrix, `ALFS_CAMPAIGN_FULL=1`) on {time.strftime('%Y-%m-%d')} "
            f"({os.cpu_count()} cores, shared with other work); do not edit by hand._\n\n"
            f"{text}\n{END}")
    old = doc.read_text(encoding="utf-8") if doc.exists() else "# Hazard table\n"
    if BEGIN in old and END in old:
        a, b = old.index(BEGIN), old.index(END) + len(END)
        new = old[:a] + body + old[b:]
    else:
        new = old.rstrip("\n") + "\n\n## Fault campaign (issue 12): every fault on the simulated bench\n\n" + body + "\n"
    doc.write_text(new, encoding="utf-8")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--from-results", nargs="*", default=None)
    ap.add_argument("--doc", default=str(REPO / "docs" / "safety.md"))
    ap.add_argument("--out", default=str(REPO / "out" / "fault_campaign"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = [Path(f) for f in args.from_results] if args.from_results else \
        [run_campaign(k + 1, out) for k in range(args.runs)]
    rows = aggregate(files)
    text = table(rows)
    print(text)
    write_doc(Path(args.doc), text, len(files), files)
    (out / "aggregate.json").write_text(json.dumps(rows, indent=1, default=str))
    print(f"\nwrote the table into {args.doc} ({len(rows)} scenarios, {len(files)} runs)")


if __name__ == "__main__":
    main()
