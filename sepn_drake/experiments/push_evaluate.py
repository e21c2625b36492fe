"""What an object-scene model predicts, on frames it never trained on (issue 34, item 3).

For each checkpoint, on the test split of an object-scene recording (``diagrams/push.yaml``):

- flow error on the object's pixels against zero flow, as Table I measures the arm's: cm^2
  per moving pixel (> 1 mm), pooled over the test pairs; and the same on the arm's pixels;
- the object's pose prediction: the encoder's poses of frame t rolled through the learned
  transition with the recorded commands 1 and 10 steps (a step: the training pairs'
  ``frame_step`` frames), the object channel's translation (cm) and rotation (degrees)
  against the true object pose then (the angle to the nearest of the square box's four
  turns: its image tells its yaw modulo 90 degrees); beside a still object (the encoder's
  own object pose at t, held) and the true pose at t held; split into windows in which the
  object is
  pushed (it moves in some frame of the window) and windows in which it rests.

    python -m sepn_drake.experiments.push_evaluate runs/push_sepn/best.pt \
        runs/push_sepn_ja/best.pt --data data/push --out outputs/push/evaluation
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import h5py
import numpy as np
import torch

from ..data.dataset import FramePairDataset, batches, trajectory_split
from ..files import write_atomically
from ..learning import losses
from ..learning.checkpoints import load_model
from ..sim import se3_torch
from ..sim.ground_truth import NUM_PARTS, OBJECT_PART
from ..sim.object_scene import symmetric_turns_about_z

STEPS = (1, 10)


def flow_by_part(model, dataset, pairs: int = 800, seed: int = 0) -> dict:
    """Table I's flow error on the arm's and on the object's pixels, with zero flow's."""
    rng = np.random.default_rng(seed)
    indices = rng.choice(len(dataset), size=min(pairs, len(dataset)), replace=False)
    sums = {g: np.zeros(3) for g in ("arm", "object")}  # error, zero-flow error, moving
    with torch.no_grad():
        for batch in batches(dataset, indices):
            out = model(batch)
            valid = losses.has_depth(batch["points"])
            parts = batch["parts"]
            for group, where in (("arm", (parts >= 1) & (parts <= NUM_PARTS)),
                                 ("object", parts == OBJECT_PART)):
                e, n = losses.flow_error_terms(out["flow"], batch["flow"], valid & where)
                z, _ = losses.flow_error_terms(torch.zeros_like(batch["flow"]), batch["flow"],
                                               valid & where)
                sums[group] += [e.sum().item(), z.sum().item(), n.sum().item()]
    result = {}
    for group, (e, z, n) in sums.items():
        result[group] = {"flow_error": e / max(n, 1), "zero_flow_error": z / max(n, 1),
                         "zero_flow_ratio": z / max(e, 1e-12), "moving_pixels": int(n)}
    return result


def _test_trajectories(dataset: FramePairDataset, split: str = "test"):
    for path in dataset.metadata["shards"]:
        with h5py.File(path, "r") as f:
            for name in f:
                if name.startswith("trajectory_") and trajectory_split(
                        f"{Path(path).stem}/{name}") == split:
                    g = f[name]
                    yield {k: g[k][()] for k in ("points", "position", "object_pose",
                                                 "object_moved")}


def _pose_errors(predicted: np.ndarray, true: np.ndarray, turns: int = 4
                 ) -> tuple[float, float]:
    """(cm, degrees) between a (3, 4) pose and a (4, 4) one, the angle to the nearest of
    the box's ``turns`` symmetric equivalents (the image tells no more)."""
    t = 100 * float(np.linalg.norm(predicted[:3, 3] - true[:3, 3]))
    R = predicted[:3, :3].T @ true[:3, :3] @ symmetric_turns_about_z(turns)
    cosine = (np.trace(R, axis1=1, axis2=2) - 1) / 2
    return t, float(np.degrees(np.arccos(np.clip(cosine, -1, 1))).min())


def object_prediction(model, dataset: FramePairDataset, starts: int = 400, seed: int = 0,
                      split: str = "test") -> dict:
    """The object channel's k-step prediction errors (module docstring)."""
    s, dt = dataset.step, dataset.dt
    horizon = max(STEPS)
    rng = np.random.default_rng(seed)
    trajectories = list(_test_trajectories(dataset, split))
    if not trajectories:
        raise ValueError(f"{dataset.root} has no {split} trajectories.")
    per = max(1, starts // len(trajectories))
    rows = []
    with torch.no_grad():
        for traj in trajectories:
            T = len(traj["position"])
            t0 = rng.choice(T - horizon * s, size=min(per, T - horizon * s), replace=False)
            points = torch.from_numpy(traj["points"][t0])
            q = torch.from_numpy(traj["position"][t0].astype(np.float32))
            poses = model.poses(points, q if model.config.joint_angles else None)
            encoded = poses[:, OBJECT_PART].numpy()
            for k in range(1, horizon + 1):
                a, b = t0 + (k - 1) * s, t0 + k * s
                u = torch.from_numpy(((traj["position"][b] - traj["position"][a]) / dt)
                                     .astype(np.float32))
                poses = se3_torch.compose(model.transition(poses, u), poses)
                if k not in STEPS:
                    continue
                for i, start in enumerate(t0):
                    end = start + k * s
                    true = traj["object_pose"][end]
                    pushed = bool(traj["object_moved"][start:end].any())
                    rows.append({"steps": k, "pushed": pushed,
                                 "model": _pose_errors(poses[i, OBJECT_PART].numpy(), true),
                                 "still": _pose_errors(encoded[i], true),
                                 "true_still": _pose_errors(traj["object_pose"][start], true)})
    result = {}
    for k in STEPS:
        for pushed in (True, False):
            chosen = [r for r in rows if r["steps"] == k and r["pushed"] == pushed]
            key = f"{k}_step_{'pushed' if pushed else 'resting'}"
            result[key] = {"windows": len(chosen)}
            for name in ("model", "still", "true_still"):
                if chosen:
                    errors = np.array([r[name] for r in chosen])
                    result[key][name] = {"cm": float(np.median(errors[:, 0])),
                                         "deg": float(np.median(errors[:, 1])),
                                         "cm_mean": float(errors[:, 0].mean()),
                                         "deg_mean": float(errors[:, 1].mean())}
    return result


def moved_share(root) -> dict:
    """The share of frames in which the object moves, over a recording's shards."""
    moved = frames = 0
    for path in sorted(Path(root).glob("shard-*.h5")):
        with h5py.File(path, "r") as f:
            for name in f:
                if name.startswith("trajectory_"):
                    m = f[name]["object_moved"][()]
                    moved, frames = moved + int(m.sum()), frames + len(m)
    return {"frames": frames, "moved_frames": moved, "moved_share": moved / max(frames, 1)}


def evaluate(checkpoints: list[str], data: str, out_dir: str | None = None,
             pairs: int = 800, starts: int = 400) -> dict:
    results = {"data": moved_share(data), "models": {}}
    for path in checkpoints:
        model, checkpoint = load_model(path)
        step = int(checkpoint["train_config"]["frame_step"])
        dataset = FramePairDataset(data, split="test", step=step)
        results["models"][str(path)] = {
            "kind": model.config.kind, "test_pairs": len(dataset),
            "flow": flow_by_part(model, dataset, pairs),
            "object_prediction": object_prediction(model, dataset, starts)}
    if out_dir:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_atomically(out / "push_evaluation.json", json.dumps(results, indent=1))
        write_atomically(out / "push_evaluation.md", markdown(results))
    return results


def markdown(results: dict) -> str:
    d = results["data"]
    lines = [f"Object moves in {d['moved_share']:.1%} of {d['frames']} frames.", "",
             "| model | arm flow (zero) cm^2 | arm ratio | object flow (zero) cm^2 "
             "| object ratio |", "|---|---|---|---|---|"]
    for path, r in results["models"].items():
        a, o = r["flow"]["arm"], r["flow"]["object"]
        lines.append(f"| {r['kind']} ({Path(path).parent.name}) | {a['flow_error']:.4f} "
                     f"({a['zero_flow_error']:.4f}) | {a['zero_flow_ratio']:.2f}x | "
                     f"{o['flow_error']:.4f} ({o['zero_flow_error']:.4f}) | "
                     f"{o['zero_flow_ratio']:.2f}x |")
    lines += ["", "Object pose prediction, median over windows (cm / degrees): the model's "
              "k-step prediction, a still object at the encoder's pose, at the true pose.", "",
              "| model | window | n | model | still (encoder) | still (true) |",
              "|---|---|---|---|---|---|"]
    for r in results["models"].values():
        for key, v in r["object_prediction"].items():
            if "model" not in v:
                continue
            cells = [f"{v[n]['cm']:.2f} / {v[n]['deg']:.1f}" for n in
                     ("model", "still", "true_still")]
            lines.append(f"| {r['kind']} | {key} | {v['windows']} | " + " | ".join(cells)
                         + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+")
    parser.add_argument("--data", required=True, help="an object-scene recording")
    parser.add_argument("--out", default="outputs/push/evaluation")
    parser.add_argument("--pairs", type=int, default=800)
    parser.add_argument("--starts", type=int, default=400)
    args = parser.parse_args(argv)
    results = evaluate(args.checkpoints, args.data, args.out, args.pairs, args.starts)
    print(markdown(results))


if __name__ == "__main__":
    main()
