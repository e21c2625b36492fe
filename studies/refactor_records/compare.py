"""Compares two records of ``record.py`` (README.md in this folder) and prints a sha256 of
each part of each, and whether they agree.

    python studies/refactor_records/compare.py BEFORE_PREFIX AFTER_PREFIX

Shards are compared by content read with h5py (every dataset's dtype, shape and bytes and
every attribute, of the file and of each group and dataset), not as files. Wall-clock
figures (a run's wall time, control rate and step times) differ from run to run and are
left out of the push and servo records; everything else in them must match exactly.
Exits 1 when anything differs.
"""

import csv
import hashlib
import io
import json
import re
import sys
from pathlib import Path

import h5py
import numpy as np

# Record fields that time the run on the wall clock.
WALL_CLOCK_KEYS = {"wall_s", "control_hz", "step_ms_mean", "step_ms_max", "compute_ms_mean",
                   "compute_ms_max", "mean_compute_ms"}


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def attrs_bytes(attrs) -> bytes:
    return repr(sorted((k, repr(np.asarray(v).tolist()), str(np.asarray(v).dtype))
                       for k, v in attrs.items())).encode()


def hdf5_digest(path: Path) -> str:
    h = hashlib.sha256()

    def visit(name, obj):
        h.update(name.encode() + attrs_bytes(obj.attrs))
        if isinstance(obj, h5py.Dataset):
            array = np.ascontiguousarray(obj[()])
            h.update(f"{array.dtype}{array.shape}".encode() + array.tobytes())

    with h5py.File(path, "r") as f:
        h.update(attrs_bytes(f.attrs))
        f.visititems(visit)
    return h.hexdigest()


def without_wall_clock(record):
    """The record less its wall-clock fields, at any depth (summary.json nests them)."""
    if isinstance(record, dict):
        return {k: without_wall_clock(v) for k, v in record.items()
                if k not in WALL_CLOCK_KEYS}
    if isinstance(record, list):
        return [without_wall_clock(v) for v in record]
    return record


def jsonl_digest(path: Path) -> str:
    # Keys in the file's order: a record's field order is part of its bytes.
    records = [without_wall_clock(json.loads(line)) for line in path.read_text().splitlines()]
    return sha(json.dumps(records).encode())


def json_digest(path: Path) -> str:
    return sha(json.dumps(without_wall_clock(json.loads(path.read_text()))).encode())


def csv_digest(path: Path) -> str:
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    return sha(json.dumps([without_wall_clock(r) for r in rows]).encode())


def push_summary_digest(path: Path) -> str:
    """summary.md less its wall-clock figures: the 'median time' and 'wall time' lines and
    each row's wall (s) and control Hz columns."""
    kept = []
    for line in path.read_text().splitlines():
        if line.startswith(("- median time:", "- wall time:")):
            continue
        cells = line.split("|")
        if len(cells) == 12 and not line.startswith("|---"):  # a table row: drop wall, Hz
            cells[8:10] = ["", ""]
        kept.append("|".join(cells))
    return sha("\n".join(kept).encode())


def digests(prefix: str) -> dict[str, str]:
    """{part: sha256} of one record."""
    found = {}
    rec = Path(f"{prefix}_rec")
    for path in sorted(rec.rglob("*.h5")):
        name = str(path.relative_to(rec))
        found[f"rec/{name} (contents)"] = hdf5_digest(path)
        found[f"rec/{name} (file)"] = sha(path.read_bytes())
    for path in sorted(rec.rglob("*.yaml")):
        found[f"rec/{path.relative_to(rec)}"] = sha(path.read_bytes())
    for kind in ("push", "servo"):
        folder = Path(f"{prefix}_{kind}")
        for path in sorted(folder.rglob("*")):
            name = f"{kind}/{path.relative_to(folder)}"
            if path.name == "results.jsonl":
                found[name] = jsonl_digest(path)
            elif path.name == "summary.md" and kind == "push":
                found[name] = push_summary_digest(path)
            elif path.suffix == ".json":
                found[name] = json_digest(path)
            elif path.suffix == ".csv":
                found[name] = csv_digest(path)
    found["dataset.txt"] = sha(Path(f"{prefix}_dataset.txt").read_bytes())
    return found


def main(before: str, after: str) -> int:
    a, b = digests(before), digests(after)
    differ = 0
    for name in sorted(set(a) | set(b)):
        same = a.get(name) == b.get(name)
        # A shard's file bytes are shown, not counted: HDF5 may lay out the same contents
        # otherwise (the recorder writes no timestamps, so on one machine they agree too).
        counted = not name.endswith("(file)")
        differ += counted and not same
        verdict = "same" if same else "DIFFERENT" if counted else "differs"
        print(f"{verdict:9} {name}: {a.get(name, '-')[:16]} {b.get(name, '-')[:16]}")
    # The servo's summary.md rounds wall-clock rates into its prose: not compared.
    print(f"{len(a)} parts before, {len(b)} after; {differ} differ (file bytes not counted).")
    overall = [sha(json.dumps({k: v for k, v in d.items() if not k.endswith("(file)")},
                              sort_keys=True).encode())[:16] for d in (a, b)]
    print(f"all parts: before {overall[0]}, after {overall[1]}")
    return 1 if differ else 0


if __name__ == "__main__":
    if len(sys.argv) != 3 or re.search(r"_(rec|push|servo)$", sys.argv[1]):
        raise SystemExit(__doc__)
    sys.exit(main(*sys.argv[1:]))
