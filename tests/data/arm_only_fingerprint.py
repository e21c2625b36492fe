"""The fingerprint of a short arm-only recording, and the check of a recording against it.

``tests/data/arm_only_fingerprint.json`` holds the fingerprint of 8 frames of an arm-only
recording (``diagrams/sim.yaml``, seed [0, 0]) as the code recorded them before the object
scene existed (commit 803424c). ``tests/sim/test_object_scene.py`` records the same frames
with today's code and checks them against it: the object feature leaves an arm-only
recording as it was.

What is compared, and how
-------------------------
* Exactly, by sha256: integer and label arrays (``parts``, ``noisy_parts``), strings,
  booleans and numbers of the attributes and the shard metadata (its config YAML, the
  intrinsics, the names), and every array's dtype and shape.
* Within a tolerance: float arrays. A small one (at most ``SMALL`` values: the joint
  states, link poses, times, camera poses) is stored whole and compared value by value.
  An image is stored as sums: ``points``, ``noisy_points`` and ``part_share`` summed per
  frame, channel and label (the pixels of each part of ``parts`` / ``noisy_parts``, which
  compare exactly), the part moments per frame, part and channel over all pixels; with
  each sum the sum of absolute values, the image's largest absolute value, and ``SAMPLE``
  of its nonzero values at stored, seeded positions.

The tolerance
-------------
A value may differ by ``ULPS`` = 8 float32 roundings of its size: ``ULPS * EPS * s``,
``EPS`` = 2**-23 (float32's spacing at 1). ``s`` is the image's (or small array's) largest
absolute value for single values, and the sum of absolute values for a sum (where every
term may be off by ``ULPS * EPS`` of itself). Why 8:

* Measured: the first fingerprint (a sha256 per array, written on an AVX2 CPU) failed on a
  2-core AMD EPYC with AVX-512 and bf16 units in ``points``, ``part_moments`` and their
  noisy copies, and in nothing else. The cause is not the renderer: the Baxter mesh cache
  (``sepn_drake.sim.baxter_model``, built once on each machine) differs. trimesh's
  ``fix_normals`` turns each closed piece of a mesh outward by the sign of its volume, and
  one flat four-face piece of ``upper_shoulder/S0.obj`` has a volume that is zero up to
  rounding (2.8e-22 m^3 summed one way); with numpy's AVX-512 kernels that rounding falls
  to the other sign than on AVX2, so the piece is wound the other way (the vertices are
  identical; four faces of S0 and the signs of a few zero normals differ). Built with
  numpy's AVX-512 kernels switched off (``NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL"``),
  the EPYC builds the AVX2 machine's cache and records every array bit for bit as the
  first fingerprint hashed it; swapping those four faces alone in its own cache does the
  same.
* The recordings of the two caches differ in 62 of the 115 200 point values and 26 of the
  1 075 200 moment values (and 96 / 28 of the noisy copies), each by 1 or 2 float32 ulps
  (at most 1.2e-7 m, 1.3e-7 of the value); labels, shares, joint states and poses are
  identical. That is the size of a reordered float32 sum of a few terms, which is our
  reading of it (not traced inside Mesa): a pixel's depth interpolates the triangle's
  three vertices in their order, which the winding sets, and reordering a float32 sum of
  N terms moves it by up to about (N - 1) * EPS * sum|terms|, 2 ulps for 3. 8 ulps is four
  times the observed difference, and room for a sum of up to 9 terms reordered.
* Still small: 8 float32 ulps of the largest point (2.3 m) is 2.2e-6 m, and a per-label
  sum allows 8 * EPS * |z| (1.4e-6 m at the arm's 1.5 m) for each of its pixels. Measured
  on these frames (``test_a_real_change_fails_the_check``): the least-seen link's (w2,
  212 pixels) points moved 1e-4 m further along their rays are 71 tolerances off, 1e-5 m
  7, 1e-6 m passes; 1e-4 m in a link's pose is 76 tolerances off; every float32 value
  moved 8 ulps passes, 9 fails. The two caches' recordings are at most 0.0013 tolerances
  apart in any sum, and 0.09 in any value (1.2e-7 against 8 ulps of the largest).

The float sums and statistics themselves are taken in float64, where their own order
changes them by about 1e-16 of their size: nothing next to the tolerance.

Where the stored values come from
---------------------------------
Written by ``python tests/data/arm_only_fingerprint.py > tests/data/arm_only_fingerprint.json``
with the code of commit 803424c on the import path (``git archive 803424c | tar -x -C
OLD``, then ``PYTHONPATH=OLD`` from ``OLD``) and a fresh mesh cache built as on AVX2
(``SEPN_DRAKE_CACHE`` to an empty folder, ``NPY_DISABLE_CPU_FEATURES`` as above). Every
entry keeps the sha256 of its array as that recording holds it (``sha256``, compared for
exact entries; ``sha256_as_recorded``, not compared, for float ones); each one equals the
first fingerprint's (``git show 7d9a0ce:tests/data/arm_only_fingerprint.json``), so the
floats stored here are that recording's. The same machine records bit for bit the same
arrays with 803424c's code as with today's.
"""

from __future__ import annotations

import hashlib
import json
import sys

import numpy as np

FRAMES = 8
ULPS = 8
EPS = float(np.finfo(np.float32).eps)  # 2**-23
SMALL = 1024  # float arrays of at most this many values are stored whole
SAMPLE = 64  # nonzero values of each image stored at seeded positions
SAMPLE_SEED = 41
# The images summed per label, and the label image that names their pixels' parts.
LABELLED_BY = {"points": "parts", "part_share": "parts", "noisy_points": "noisy_parts"}
LABELS = ("parts", "noisy_parts")


def record(frames: int = FRAMES) -> dict:
    """{name: value}: the recorded arrays by name, ``attrs.*`` the trajectory's attributes,
    ``metadata.*`` its shard's metadata (less the package version, which changes with every
    release and not with the data)."""
    from sepn_drake.config import DIAGRAMS_DIR, load_station_config
    from sepn_drake.data.recorder import Recorder, single_threaded_rendering
    from sepn_drake.data.shards import shard_metadata

    single_threaded_rendering()
    config = load_station_config(DIAGRAMS_DIR / "sim.yaml")
    recorder = Recorder(config)
    trajectory = recorder.record_trajectory(np.random.SeedSequence([0, 0]), frames)
    out = {name: np.asarray(a) for name, a in trajectory["data"].items()}
    out.update({f"attrs.{k}": v for k, v in trajectory["attrs"].items()})
    meta = shard_metadata(config, recorder.intrinsics, recorder.X_WC, 0,
                          recorder.sensor_intrinsics)
    meta.pop("package_version")
    out.update({f"metadata.{k}": v for k, v in meta.items()})
    return out


def _bytes(name: str, value) -> bytes:
    """What the first fingerprint hashed for ``name`` (so the sha256 stay comparable)."""
    if name.startswith("metadata."):
        return value.tobytes() if isinstance(value, np.ndarray) else str(value).encode()
    if isinstance(value, str):
        return value.encode()
    return np.ascontiguousarray(value).tobytes()


def _sha256(name: str, value) -> str:
    return hashlib.sha256(_bytes(name, value)).hexdigest()


def _is_float_array(value) -> bool:
    return isinstance(value, np.ndarray) and np.issubdtype(value.dtype, np.floating)


def _image_sums(name: str, a: np.ndarray, recording: dict) -> tuple[np.ndarray, np.ndarray]:
    """(sums, sums of |a|): per frame, channel and label for a labelled image, else over
    the pixels (the last two axes)."""
    a = a.astype(np.float64)
    if name not in LABELLED_BY:
        return a.sum(axis=(-2, -1)), np.abs(a).sum(axis=(-2, -1))
    labels = recording[LABELLED_BY[name]].astype(np.int64)  # (T, h, w)
    n = int(labels.max()) + 1 if labels.size else 1
    T = a.shape[0]
    flat = a.reshape(T, -1, labels[0].size)  # (T, C, h * w)
    sums = np.zeros(flat.shape[:2] + (n,))
    abs_sums = np.zeros_like(sums)
    for t in range(T):
        for c in range(flat.shape[1]):
            sums[t, c] = np.bincount(labels[t].ravel(), flat[t, c], minlength=n)
            abs_sums[t, c] = np.bincount(labels[t].ravel(), np.abs(flat[t, c]), minlength=n)
    shape = a.shape[1:-2] + (n,)
    return sums.reshape((T,) + shape), abs_sums.reshape((T,) + shape)


def _float_entry(name: str, a: np.ndarray, recording: dict) -> dict:
    entry = {"compare": "tolerance", "dtype": str(a.dtype), "shape": list(a.shape),
             "sha256_as_recorded": _sha256(name, a),
             "max_abs": float(np.abs(a).max(initial=0.0))}
    if a.size <= SMALL:
        entry["values"] = a.astype(np.float64).tolist()
        return entry
    sums, abs_sums = _image_sums(name, a, recording)
    entry["sums_over"] = "pixels of each label" if name in LABELLED_BY else "pixels"
    entry["sums"] = sums.tolist()
    entry["abs_sums"] = abs_sums.tolist()
    nonzero = np.flatnonzero(a)
    index = np.sort(np.random.default_rng(SAMPLE_SEED).choice(
        nonzero, min(SAMPLE, len(nonzero)), replace=False))
    entry["sample_index"] = index.tolist()
    entry["sample"] = a.ravel()[index].astype(np.float64).tolist()
    return entry


def fingerprint(recording: dict) -> dict:
    """{name: entry} of a ``record()``: exact entries (a sha256) and float ones (module
    docstring)."""
    out = {}
    for name, value in sorted(recording.items()):
        if _is_float_array(value):
            out[name] = _float_entry(name, value, recording)
        else:
            out[name] = {"compare": "exact", "sha256": _sha256(name, value)}
            if isinstance(value, np.ndarray):
                out[name].update(dtype=str(value.dtype), shape=list(value.shape))
    return out


def tolerance(scale) -> np.ndarray:
    return ULPS * EPS * np.asarray(scale, np.float64)


def _worst(now, before, scale) -> float:
    """The largest |now - before| in tolerances (inf where shapes differ)."""
    now, before = np.asarray(now, np.float64), np.asarray(before, np.float64)
    if now.shape != before.shape:
        return np.inf
    off = np.abs(now - before)
    tol = np.broadcast_to(tolerance(scale), off.shape)
    if off.size == 0:
        return 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(tol > 0, off / tol, np.where(off > 0, np.inf, 0.0))
    return float(ratio.max())


def measure(recording: dict, stored: dict) -> dict:
    """{name: {statistic: worst difference in tolerances}} for the float entries (above 1
    fails), and {name: "differs"} for an exact entry that differs or a missing name."""
    out = {}
    for name, entry in sorted(stored.items()):
        if name not in recording:
            out[name] = "missing"
            continue
        value = recording[name]
        if entry["compare"] == "exact":
            same = _sha256(name, value) == entry["sha256"]
            if isinstance(value, np.ndarray):
                same = same and [str(value.dtype), list(value.shape)] == [entry["dtype"],
                                                                          entry["shape"]]
            if not same:
                out[name] = "differs"
            continue
        if not _is_float_array(value) or [str(value.dtype), list(value.shape)] != [
                entry["dtype"], entry["shape"]]:
            out[name] = "differs (dtype or shape)"
            continue
        scale = entry["max_abs"]
        worst = {"max_abs": _worst(np.abs(value).max(initial=0.0), scale, scale)}
        if "values" in entry:
            worst["values"] = _worst(value, entry["values"], scale)
        else:
            sums, abs_sums = _image_sums(name, value, recording)
            worst["sums"] = _worst(sums, entry["sums"], entry["abs_sums"])
            worst["abs_sums"] = _worst(abs_sums, entry["abs_sums"], entry["abs_sums"])
            worst["sample"] = _worst(value.ravel()[entry["sample_index"]], entry["sample"],
                                     scale)
        out[name] = worst
    for name in sorted(set(recording) - set(stored)):
        out[name] = "not in the fingerprint"
    return out


def differences(recording: dict, stored: dict) -> dict:
    """{name: why}: the entries of ``stored`` that ``recording`` does not match (empty:
    the recording is the fingerprint's, labels bit for bit and floats within tolerance)."""
    out = {}
    for name, result in measure(recording, stored).items():
        if isinstance(result, str):
            out[name] = result
        else:
            over = {k: round(v, 1) for k, v in result.items() if not v <= 1.0}
            if over:
                out[name] = f"off by more than the tolerance (in tolerances: {over})"
    return out


def dumps(fp: dict) -> str:
    """The fingerprint as JSON, an entry's every field on one line."""
    lines = []
    for name, entry in sorted(fp.items()):
        fields = [f"  {json.dumps(k)}: {json.dumps(v)}" for k, v in entry.items()]
        lines.append(f" {json.dumps(name)}: {{\n" + ",\n".join(fields) + "\n }")
    return "{\n" + ",\n".join(lines) + "\n}\n"


if __name__ == "__main__":
    if sys.argv[1:2] == ["--measure"]:  # against the stored fingerprint: worst, in tolerances
        from pathlib import Path

        stored = json.loads((Path(__file__).with_suffix(".json")).read_text())
        for name, result in measure(record(), stored).items():
            print(name, result)
    else:
        sys.stdout.write(dumps(fingerprint(record())))
