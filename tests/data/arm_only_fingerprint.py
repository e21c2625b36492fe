"""Prints the fingerprint of a short arm-only recording: a sha256 per recorded array.

``tests/data/arm_only_fingerprint.json`` holds it as recorded before the object scene
existed (commit 803424c); ``test_object_scene`` records the same frames now and compares.
Run: ``python tests/data/arm_only_fingerprint.py > tests/data/arm_only_fingerprint.json``.
"""

import hashlib
import json

import numpy as np


def fingerprint(frames: int = 8) -> dict:
    from sepn_drake.config import load_station_config
    from sepn_drake.data.recorder import Recorder, single_threaded_rendering

    single_threaded_rendering()
    config = load_station_config("diagrams/sim.yaml")
    from sepn_drake.data.shards import shard_metadata

    recorder = Recorder(config)
    trajectory = recorder.record_trajectory(np.random.SeedSequence([0, 0]), frames)
    out = {name: hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()
           for name, a in sorted(trajectory["data"].items())}
    for name, value in sorted(trajectory["attrs"].items()):
        data = value.encode() if isinstance(value, str) else np.ascontiguousarray(value).tobytes()
        out[f"attrs.{name}"] = hashlib.sha256(data).hexdigest()
    meta = shard_metadata(config, recorder.intrinsics, recorder.X_WC, 0,
                          recorder.sensor_intrinsics)
    meta.pop("package_version")  # changes with every release, not with the data
    for name, value in sorted(meta.items()):
        data = str(value).encode() if not isinstance(value, np.ndarray) else value.tobytes()
        out[f"metadata.{name}"] = hashlib.sha256(data).hexdigest()
    return out


if __name__ == "__main__":
    print(json.dumps(fingerprint(), indent=1, sort_keys=True))
