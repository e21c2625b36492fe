"""Records what a pure refactor of the station, the push loop or the dataset must leave
unchanged, for ``compare.py`` to check byte for byte (README.md in this folder).

    python studies/refactor_records/record.py PREFIX

writes, with the ``sepn_drake`` that Python imports (point PYTHONPATH at a checkout of the
commit to record):

- ``PREFIX_rec/``: two tiny arm-only recordings of ``scripts/collect_data.py`` (one
  worker): ``arm_only`` (diagrams/sim.yaml, with its noisy copy) and ``push_scene``
  (diagrams/push.yaml, the box), 2 shards of 1 trajectory of 6 frames each;
- ``PREFIX_push/``: push sweeps of ``python -m sepn_drake.experiments.push_loop`` (the
  scripted push, tasks task1 and task2 of diagrams/push_tasks.yaml, 10 s simulated), on the
  clean station (``clean/``) and the noisy one (``noisy/``): results.jsonl, summary.md;
- ``PREFIX_servo/``: arm servo sweeps of ``scripts/servo_sweep.py`` (the oracle, gn, tasks
  task0 and task1 of diagrams/tasks.yaml), clean (``clean/``) and noisy (``noisy/``):
  summary.csv, runs/;
- ``PREFIX_dataset.txt``: sha256 of every tensor of FramePairDataset items 0..5 over
  ``arm_only``, clean and with depth-noise augmentation, and over ``push_scene``.
"""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

import sepn_drake
from sepn_drake.config import DIAGRAMS_DIR, REPO_ROOT, dump_yaml, load_station_config

FRAMES, SHARDS = 6, 2
PUSH_TASKS = ["task1", "task2"]
PUSH_TIME_LIMIT = 10.0
SERVO_TASKS = ["task0", "task1"]
ITEMS = range(6)


def run(*command):
    # The child imports the same sepn_drake as this process (PYTHONPATH passed on).
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    subprocess.run([sys.executable, *map(str, command)], cwd=REPO_ROOT, env=env, check=True,
                   stdout=subprocess.DEVNULL)


def record_shards(out: Path) -> None:
    for name, base in (("arm_only", "sim.yaml"), ("push_scene", "push.yaml")):
        config = load_station_config(DIAGRAMS_DIR / base)
        config.recording.trajectory_frames = FRAMES
        config.recording.trajectories_per_shard = 1
        config.recording.seed = 5
        path = out / f"{name}.yaml"
        path.write_text(dump_yaml(config))
        run(REPO_ROOT / "scripts" / "collect_data.py", "--config", path, "--out", out / name,
            "--frames", FRAMES * SHARDS, "--workers", 1, "--no-progress")


def record_push(out: Path) -> None:
    for name, config in (("clean", "push.yaml"), ("noisy", "push_noisy.yaml")):
        # Paths from the repository root: summary.md quotes them, the same for any checkout.
        run("-m", "sepn_drake.experiments.push_loop", "--controller", "scripted",
            "--tasks", "diagrams/push_tasks.yaml", "--config", f"diagrams/{config}",
            "--time-limit", PUSH_TIME_LIMIT, "--task-names", *PUSH_TASKS, "--out", out / name)


def record_servo(out: Path) -> None:
    for name, config in (("clean", "sim.yaml"), ("noisy", "noisy.yaml")):
        run(REPO_ROOT / "scripts" / "servo_sweep.py", "--models", "oracle", "--methods", "gn",
            "--tasks", "diagrams/tasks.yaml", "--config", f"diagrams/{config}",
            "--task-names", *SERVO_TASKS, "--workers", 1, "--out", out / name)


def tensor_digest(tensor) -> str:
    array = np.ascontiguousarray(tensor.numpy())
    return hashlib.sha256(f"{array.dtype}{array.shape}".encode() + array.tobytes()).hexdigest()


def dataset_lines(rec: Path) -> list[str]:
    from sepn_drake.data.dataset import FramePairDataset

    noise = load_station_config(DIAGRAMS_DIR / "noisy.yaml").noise
    datasets = {
        "arm_only": FramePairDataset(rec / "arm_only", split=None),
        "arm_only_noisy_mix": FramePairDataset(rec / "arm_only", split=None, depth_noise=noise,
                                               noise_fraction=0.5, noise_seed=3),
        "arm_only_train": FramePairDataset(rec / "arm_only", split="train", step=1,
                                           split_seed=1),
        "push_scene": FramePairDataset(rec / "push_scene", split=None),
    }
    lines = []
    for name, dataset in datasets.items():
        # The shard paths differ between recordings; everything else must not.
        meta = {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                for k, v in dataset.metadata.items() if k != "shards"}
        lines.append(f"{name} len {len(dataset)} keys {dataset.trajectory_keys} metadata "
                     + hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest())
        for i in ITEMS:
            if i < len(dataset):
                item = dataset[i]
                lines += [f"{name}[{i}] {key} {tensor_digest(item[key])}" for key in item]
    return lines


def main(prefix: str) -> None:
    print(f"sepn_drake from {Path(sepn_drake.__file__).parent}", file=sys.stderr)
    rec, push, servo = (Path(f"{prefix}_{kind}") for kind in ("rec", "push", "servo"))
    for folder in (rec, push, servo):
        if folder.exists():
            raise SystemExit(f"{folder} exists; record into a new prefix.")
        folder.mkdir(parents=True)
    record_shards(rec)
    record_push(push)
    record_servo(servo)
    Path(f"{prefix}_dataset.txt").write_text("\n".join(dataset_lines(rec)) + "\n")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit(__doc__)
    main(sys.argv[1])
