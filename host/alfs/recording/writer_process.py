"""The recording's writer process: the only code that calls HDF5 while a session records.

Why a process: once an HDF5 write has failed (a full disk, a file-size limit), the library's state is poisoned:
closing the file fails again and the process later crashes or hangs when the library shuts down (seen here:
SIGSEGV at interpreter exit, or a hang, in every variant tried). A live session must never die of its disk, so
the session process never touches the file; this process does, and when it fails it reports the failure and
ends with ``os._exit`` (the parent reports a ``write_error`` fault and keeps stimulation's safety path intact).

Started by :class:`alfs.recording.writer.SessionRecorder` as ``python -m alfs.recording.writer_process``; talks
over its stdin/stdout with length-prefixed pickles (protocol 5), one message at a time:

parent -> child: ``("create", spec)``, ``("batch", {table: ndarray}, text_bytes)``, ``("close", final_attrs)``
child -> parent: ``("ready", info)`` | ``("flushed", rows, heap_n, cpu_s, write_s)`` | ``("closed", ok, message)``
| ``("error", table, message)``. End of input (the session process died): the file is flushed and closed.

Closing on a full disk: the close needs new space (attributes, the file's last metadata), and a close that fails
half-way leaves a file HDF5 refuses to open ("already open for write": seen on a full tmpfs when the closing
attributes were written after reopening the file). So (1) the parent keeps a closing reserve beside the file
(``spec["reserve_path"]``, allocated at the start) which this process deletes before the close; (2) the closing
attributes are written while the file is still in SWMR mode, so a failure there leaves the file as a kill -9
would (readable, everything flushed in it); (3) the closed file is opened again before "closed" is reported ok.
"""
from __future__ import annotations

import json
import os
import pickle
import re
import struct
import sys
import time

HEADER = struct.Struct("<Q")


def send(stream, obj) -> None:
    data = pickle.dumps(obj, protocol=5)
    stream.write(HEADER.pack(len(data)) + data)
    stream.flush()


def recv(stream):
    head = stream.read(HEADER.size)
    if len(head) < HEADER.size:
        raise EOFError
    n = HEADER.unpack(head)[0]
    data = stream.read(n)
    if len(data) < n:
        raise EOFError
    return pickle.loads(data)


def short_error(exc) -> str:
    """An exception in one line: HDF5's messages carry a multi-line trace; keep its first line and errno text."""
    text = str(exc)
    first = text.splitlines()[0] if text else ""
    m = re.search(r"errno = (\d+), error message = '([^']*)'", text)
    detail = f"errno {m.group(1)}: {m.group(2)}" if m else ""
    first = re.sub(r"\s*\(file write failed: time = .*$", "", first)
    return f"{type(exc).__name__}: {first}" + (f" ({detail})" if detail else "")


def _create(spec):
    import h5py

    path = spec["path"]
    f = h5py.File(path, "w" if spec["overwrite"] else "w-", libver="latest")
    for key, value in spec["attrs"].items():
        f.attrs[key] = value
    f.attrs["hdf5_version"] = h5py.version.hdf5_version
    f.attrs["h5py_version"] = h5py.version.version
    heap = f.create_dataset(spec["text_heap"], shape=(0,), maxshape=(None,), dtype="u1", chunks=(16384,))
    heap.attrs["doc"] = "UTF-8 bytes of every text column (<name>_offset, <name>_nbytes index it)"
    tables = {}
    for name, (dtype, chunk_rows, doc, columns) in spec["tables"].items():
        ds = f.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(chunk_rows,))
        ds.attrs["doc"] = doc
        ds.attrs["columns"] = columns
        tables[name] = ds
    if spec["swmr"]:
        f.swmr_mode = True
    return f, heap, tables


def release_reserve(spec) -> None:
    """Delete the closing reserve (the parent made it; see alfs.recording.writer): its space is the close's."""
    path = spec.get("reserve_path") if isinstance(spec, dict) else None
    if path:
        try:
            os.unlink(path)
        except OSError:
            pass


def write_final_attrs(f, final: dict) -> dict:
    """The closing attributes, written while the file is still open in SWMR mode (a failure leaves the file as
    a kill -9 would: readable, everything flushed before in it). Returns what this HDF5 would not take in SWMR
    mode (an older library refuses new attributes there) for :func:`write_final_attrs_reopened`."""
    deferred = {}
    for key, value in final.items():
        if key == "firmware_identity" and f.attrs.get("firmware_identity"):
            continue
        try:
            f.attrs[key] = value
        except Exception as exc:  # noqa: BLE001
            if "swmr" not in str(exc).lower():      # the disk, the file: a failure (reported by the caller)
                raise
            deferred[key] = value                   # the library's SWMR rule: after the close then
    return deferred


def write_final_attrs_reopened(path, final: dict) -> tuple[bool, str]:
    import h5py

    try:
        with h5py.File(path, "r+") as g:
            for key, value in final.items():
                g.attrs[key] = value
    except Exception as exc:  # noqa: BLE001
        return False, f"closing attributes not written after the close ({short_error(exc)})"
    return True, ""


def check_opens(path) -> tuple[bool, str]:
    """The closed file opens (what the recorder tells the operator is checked, not assumed)."""
    import h5py

    try:
        with h5py.File(path, "r"):
            pass
    except Exception as exc:  # noqa: BLE001
        return False, f"the closed file does not open ({short_error(exc)})"
    return True, ""


def main() -> None:
    inp = sys.stdin.buffer
    out = sys.stdout.buffer
    sys.stdout = sys.stderr                       # nothing else may write on the message channel
    f = None
    spec = {}
    current = "(layout)"
    try:
        msg = recv(inp)
        spec = msg[1]
        inject = spec.get("inject_write_error")   # tests: (table, after_rows)
        f, heap, tables = _create(spec)
        n = {name: 0 for name in tables}
        heap_n = 0
        send(out, ("ready", {"pid": os.getpid(), "cpu_s": time.process_time()}))
        while True:
            try:
                msg = recv(inp)
            except EOFError:                       # the session process is gone: keep what arrived
                current = "(close after the session ended)"
                release_reserve(spec)
                f.close()
                f = None
                break
            if msg[0] == "batch":
                arrays, text = msg[1], msg[2]
                t0 = time.perf_counter()
                if text:
                    current = spec["text_heap"]
                    import numpy as np
                    blob = np.frombuffer(text, dtype=np.uint8)
                    heap.resize((heap_n + blob.size,))
                    heap[heap_n:] = blob
                    heap_n += blob.size
                for name, arr in arrays.items():
                    current = name
                    if inject and inject[0] == name and n[name] + arr.shape[0] > inject[1]:
                        raise OSError(28, "No space left on device (injected by the test)")
                    ds = tables[name]
                    ds.resize((n[name] + arr.shape[0],))
                    ds[n[name]:] = arr
                    n[name] += arr.shape[0]
                current = "(flush)"
                f.flush()
                send(out, ("flushed", dict(n), heap_n, time.process_time(), time.perf_counter() - t0))
            elif msg[0] == "close":
                release_reserve(spec)              # the closing space (module docstring)
                final = msg[1] or {}
                current = "(closing attributes)"
                deferred = write_final_attrs(f, final)
                current = "(close)"
                f.flush()
                f.close()
                f = None
                ok, note = True, ""
                if deferred:                       # an HDF5 that refuses attributes in SWMR mode: after the close
                    ok, note = write_final_attrs_reopened(spec["path"], deferred)
                if ok:
                    ok, note = check_opens(spec["path"])
                send(out, ("closed", ok, note))
                break
    except Exception as exc:  # noqa: BLE001 - any failure of the file is reported, then this process ends
        release_reserve(spec)
        try:
            send(out, ("error", current, short_error(exc)))
        except OSError:
            pass
        os._exit(3)                                # never touch the poisoned library again (no atexit)
    os._exit(0)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--describe":
        print(json.dumps({"protocol": 1}))
    else:
        main()
