"""A fresh clone with nothing beside it passes its own tests (issue 8): no tracked file reads outside the
repository. The project was developed beside a folder of shared notes and data and a tool library (both
one level up); every file the tests read was copied in with its licence (host/tests/data/). This test keeps a path
into those folders, or into the machine they were on, from coming back."""
import re
import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
# the folders beside the checkout, spelt in pieces so that this file does not itself name them
_UP = re.escape(b"..") + b"/"
OUTSIDE = re.compile(_UP + b"shared\\b|" + _UP + re.escape(b".library") + b"\\b|/work/(main|shared|wt)\\b")


def _tracked_files():
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
        return [REPO / p.decode() for p in out.split(b"\0") if p]
    except (OSError, subprocess.CalledProcessError):       # an export without .git: walk the tree
        skip = {".git", ".venv", ".pio", "out", "__pycache__"}
        return [p for p in REPO.rglob("*") if p.is_file() and not skip & set(p.relative_to(REPO).parts)]


def test_no_tracked_file_points_outside_the_repository():
    hits = []
    for path in _tracked_files():
        if path == Path(__file__).resolve() or not path.is_file():
            continue
        data = path.read_bytes()
        for m in OUTSIDE.finditer(data):
            line = data.count(b"\n", 0, m.start()) + 1
            hits.append(f"{path.relative_to(REPO)}:{line}: {m.group().decode()}")
    assert not hits, "paths outside the repository (a fresh clone has nothing beside it):\n" + "\n".join(hits)


def test_the_pattern_finds_what_it_guards_against():
    up = b".." + b"/"
    for bad in (b"open('" + up + b"shared/data/x.csv')", b"cp " + up + b".library/tool", b"/work/" + b"shared/notes"):
        assert OUTSIDE.search(bad)
    assert not OUTSIDE.search(b"the shared session's folder shared_session")
