"""`--lsl-out`: a session's forces, phase and governed intensities reach an LSL inlet (machine-scope config,
hil_tests/lsl_loopback.cfg) with the values and times of their rows in the recording.

Reference: the recording itself (forces/samples, pipeline/ticks, stim/commands), written by another path of
the loop; every sample the inlet received must be a row there, equal in time and values, and every row
recorded while the inlet was connected must have been received.
"""
import io
import time

import numpy as np

from alfs.recording.reader import open_recording


def test_lsl_outlets_carry_the_recorded_rows(tmp_path, product_elf):
    import pylsl
    from alfs.session.demo import run_demo

    names = ("ALFS-forces", "ALFS-phase", "ALFS-intensities")
    got = {n: ([], []) for n in names}
    state = {"inlets": None, "t_connected": None}

    def pull():
        for n, inlet in (state["inlets"] or {}).items():
            try:
                x, t = inlet.pull_chunk(timeout=0.0, max_samples=4096)
            except Exception:          # the outlet closed at the end: what was buffered was taken before
                continue
            got[n][0].extend(x)
            got[n][1].extend(t)

    def during(session, elapsed_s):
        if state["inlets"] is None:
            src = session.outlets.source_id
            inlets = {}
            for n in names:
                found = [i for i in pylsl.resolve_byprop("name", n, minimum=1, timeout=3.0)
                         if i.source_id() == f"{src}-{n}"]
                assert len(found) == 1, f"outlet {n} of this session not found"
                inlet = pylsl.StreamInlet(found[0], max_buflen=60, processing_flags=0)
                inlet.open_stream(timeout=3.0)
                inlets[n] = inlet
            state["inlets"] = inlets
            state["t_connected"] = time.monotonic()
        pull()

    res = run_demo(5.0, tmp_path / "demo", plain=True, report=False, stream=io.StringIO(), progress=False,
                   stimulator="sim", lsl_out=True, during=during)
    pull()
    with open_recording(res.paths["recording"]) as r:
        fs = r.table("forces/samples")
        tk = r.table("pipeline/ticks")
        cm = r.table("stim/commands")
        rec = {"ALFS-forces": (np.asarray(fs.t_host_s),
                               np.column_stack([fs.tangential_n, fs.radial_n, fs.moment_nm])),
               "ALFS-phase": (np.asarray(tk.t_host_s), np.column_stack([tk.phase_pct, tk.phase_confidence])),
               "ALFS-intensities": (np.asarray(cm.t_host_s), np.asarray(cm.governed_ma))}
        warned = [e for e in r.log_events() if e.code == "lsl_out"]
    assert warned and "can see and record them" in warned[0].message
    t_on = state["t_connected"] + 0.5                       # the inlet's first half second may miss rows
    for n in names:
        t_rec, v_rec = rec[n]
        x, t = np.asarray(got[n][0], float), np.asarray(got[n][1], float)
        assert len(t) > 50, f"{n}: {len(t)} samples received"
        idx = {float(tt): i for i, tt in enumerate(t_rec)}
        rows = [idx.get(float(tt)) for tt in t]
        assert None not in rows, f"{n}: a sample whose time is no recorded row's"
        rows = np.array(rows)
        both_nan = np.isnan(x) & np.isnan(v_rec[rows])
        assert np.all((x == v_rec[rows]) | both_nan), f"{n}: values differ from the recorded rows"
        assert np.all(np.diff(rows) > 0), f"{n}: out of order or repeated"
        # every row recorded while the inlet was connected was received (to the last one received)
        want = np.flatnonzero((t_rec >= t_on) & (t_rec <= t.max()))
        assert set(want) <= set(rows.tolist()), f"{n}: {len(set(want) - set(rows.tolist()))} rows not received"
    assert np.nanmax(np.asarray(got["ALFS-intensities"][0], float)) > 0      # stimulation was published
