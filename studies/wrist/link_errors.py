"""How faithful each link's pose is, per link, on a recording no model trained on.

    python studies/wrist/link_errors.py --data data/dev_seed31 \\
        --checkpoints models/checkpoints/table1_sensor/sepn.pt runs/wrist_*/best.pt \\
        --out studies/wrist/results/link_errors_dev31.json

For each SE3-Pose-Net checkpoint, over ``--pairs`` frames spread evenly over every
trajectory of ``--data`` (all of it: a development recording, other seeds than the
training data's): the mean camera-frame rotation error of pose channels 1..7 against links
s0..w2 (degrees; what ``scripts/evaluate.py`` and the validation log call the link
rotation error), the mean translation error (cm), and the error of each joint's relative
rotation (channel k in channel k-1's frame against link k in link k-1's: how well the pose
space resolves the joint itself). The goal of issue 27: the w0 and w1 links' rotation error
within 2x of the worst of the four above.
"""

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from sepn_drake.data.dataset import FramePairDataset, batches
from sepn_drake.files import write_atomically
from sepn_drake.learning import losses
from sepn_drake.learning.checkpoints import load_model
from sepn_drake.sim.baxter_model import PART_NAMES

LINKS = PART_NAMES  # link k is the one joint k turns


def sample(dataset, pairs: int) -> list[dict]:
    """The frames every checkpoint is measured on, read once: ``pairs`` spread evenly over
    the recording, in batches of 32, with what the measure reads."""
    indices = np.unique(np.linspace(0, len(dataset) - 1, pairs).astype(int))
    return [{k: b[k] for k in ("points", "joint_angles", "poses")}
            for b in batches(dataset, indices, 32)]


@torch.no_grad()
def link_errors(path: str, dataset, frames: list[dict]) -> dict:
    model, checkpoint = load_model(path, resolution=dataset.resolution,
                                   intrinsics=dataset.intrinsics)
    model.eval()
    rotation, translation, relative = [], [], []
    for batch in frames:
        q = batch["joint_angles"] if model.config.joint_angles else None
        poses = model.poses(batch["points"], q).float()
        r, t = losses.link_pose_distances(poses, batch["poses"])
        rotation.append(r)
        translation.append(t)
        relative.append(losses.relative_link_distances(poses, batch["poses"]))
    rot = torch.cat(rotation).mean(0).tolist()
    rel = torch.cat(relative).mean(0).tolist()
    upper = max(rot[:4])
    return {"checkpoint": path, "iteration": checkpoint.get("iteration"),
            "frames": sum(len(b["points"]) for b in frames),
            "link_rotation_deg": dict(zip(LINKS, rot, strict=True)),
            "link_translation_cm": dict(zip(LINKS, torch.cat(translation).mean(0).tolist(),
                                            strict=True)),
            "relative_rotation_deg": {LINKS[k]: v for k, v in
                                      zip(losses.RELATIVE_LINKS, rel, strict=True)},
            # the goal: w0 and w1 links within 2x of the worst of s0..e1
            "wrist_over_upper": max(rot[4], rot[5]) / upper}


def markdown(rows: list[dict]) -> str:
    lines = ["| checkpoint | link rotation s0 s1 e0 e1 w0 w1 (deg) | w0, w1 over worst above "
             "(goal <= 2) | relative rotation s1 e0 e1 w0 w1 (deg) | translation mean (cm) |",
             "|---|---|---|---|---|"]
    for r in rows:
        rot = " ".join(f"{r['link_rotation_deg'][k]:.2f}" for k in LINKS[:6])
        rel = " ".join(f"{v:.2f}" for v in r["relative_rotation_deg"].values())
        trans = np.mean(list(r["link_translation_cm"].values()))
        lines.append(f"| {r['checkpoint']} | {rot} | {r['wrist_over_upper']:.2f} | {rel} | "
                     f"{trans:.2f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", required=True, help="a development recording's shards")
    parser.add_argument("--checkpoints", nargs="+", required=True)
    parser.add_argument("--pairs", type=int, default=1200)
    parser.add_argument("--out", required=True, help="a .json file (and .md beside it)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    dataset = FramePairDataset(args.data, split=None)
    frames = sample(dataset, args.pairs)
    rows = []
    for path in args.checkpoints:
        rows.append(link_errors(path, dataset, frames))
        print(markdown(rows[-1:]).splitlines()[-1], flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(out, json.dumps({"data": args.data, "rows": rows}, indent=1))
    write_atomically(out.with_suffix(".md"), markdown(rows))
    print(markdown(rows))


if __name__ == "__main__":
    main()
