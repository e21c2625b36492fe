"""Evaluation of trained models: the prediction table and pose-space diagnostics.

Behind ``scripts/evaluate.py``. For each checkpoint and each test set:

- flow error (Table I): cm^2 per moving pixel (> 1 mm), pooled over the test pairs
  (``losses.flow_error_terms``), beside the zero-flow predictor's;
- segmentation: mean IoU of the predicted masks (argmax) against the true parts after
  Hungarian matching of predicted channels to true parts;
- for SE3-Pose-Nets, whether the pose space can steer:
  - drift: ||P_{t+n} - D_{n-1} ... D_0 P_t|| between the encoder's poses n steps later and
    the start poses composed with n predicted deltas (n up to 30 steps);
  - rank correlation (Spearman) between pose-space distance and joint-space distance over
    random pairs of test frames, beside the same measure on the true link poses;
  - per-joint sensitivity: how much the learned poses move when one joint alone moves
    +-3 degrees, over how much the true link poses move, each normalised by the spread of
    its pose space over the test set (1 = the joint is as visible to the learned pose
    space as to the true one).
"""

import csv
import io
import itertools
import json
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from scipy.stats import spearmanr

from ..config import NUM_JOINTS
from ..data.dataset import FramePairDataset, batches, collate
from ..data.sampling import sample_configurations
from ..files import save_figure, write_atomically
from ..sim import se3, se3_torch
from ..sim.baxter_model import PART_NAMES
from ..sim.ground_truth import NUM_PARTS
from ..sim.station import joint_limits, make_station, set_arm_positions
from ..visualize import part_image_rgb
from . import losses
from .checkpoints import load_model

MAX_DRIFT_STEPS = 30

# Table I of the paper: flow error of each model on its simulated / real test data.
PAPER_FLOW_ERROR = {"sepn": (0.044, 0.234), "sepn_ja": (0.038, 0.224),
                    "se3net": (0.030, 0.221), "se3net_ja": (0.024, 0.212),
                    "flow": (0.035, 0.228), "flow_ja": (0.030, 0.218)}


def privileged_labels(train_config: dict, kind: str) -> str:
    """Which simulator labels beyond the paper's (flow, association) a run of model
    ``kind`` trained with: link poses reach only models with poses, part labels only
    models with masks (``training.compute_losses``)."""
    family = kind.removesuffix("_ja")
    used = [name for key, name, families in (
        ("link_pose_weight", "link poses", ("sepn",)),
        ("link_relative_weight", "link poses' relative rotations", ("sepn",)),
        ("link_metric_weight", "link poses' pairwise distances", ("sepn",)),
        ("mask_label_weight", "part labels", ("sepn", "se3net")))
        if train_config.get(key) and family in families]
    return ", ".join(used) or "none"


def _pose_vectors(poses: torch.Tensor) -> np.ndarray:
    return poses.flatten(1).double().numpy()


@torch.no_grad()
def pose_sample(model, dataset, frames: int = 300, seed: int = 0) -> dict:
    """Test frames for the pose-space measures, read once: their batches, the model's
    poses of them, and the generator that drew them (the Spearman pairs continue it)."""
    rng = np.random.default_rng(seed)
    indices = rng.choice(len(dataset), size=min(frames, len(dataset)), replace=False)
    sample = list(batches(dataset, indices))
    poses = [model.poses(b["points"], b["joint_angles"] if model.config.joint_angles else None)
             for b in sample]
    return {"batches": sample, "poses": poses, "rng": rng}


@torch.no_grad()
def prediction_metrics(model, dataset, pairs: int = 800, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    indices = rng.choice(len(dataset), size=min(pairs, len(dataset)), replace=False)
    err = zero = moving = 0.0
    confusion = None
    for batch in batches(dataset, indices):
        out = model(batch)
        valid = losses.has_depth(batch["points"])
        e, n = losses.flow_error_terms(out["flow"], batch["flow"], valid)
        z, _ = losses.flow_error_terms(torch.zeros_like(batch["flow"]), batch["flow"], valid)
        err, zero, moving = err + e.sum().item(), zero + z.sum().item(), moving + n.sum().item()
        if "masks" in out:
            K = out["masks"].shape[1]
            pred = out["masks"].argmax(1)[valid].numpy()
            true = batch["parts"][valid].numpy()
            parts = len(dataset.metadata.get("part_names", ())) or NUM_PARTS  # 8: the object
            c = np.zeros((K, parts + 1), np.int64)
            np.add.at(c, (pred, true), 1)
            confusion = c if confusion is None else confusion + c
    result = {"flow_error": err / max(moving, 1), "zero_flow_error": zero / max(moving, 1)}
    result["zero_flow_ratio"] = result["zero_flow_error"] / max(result["flow_error"], 1e-12)
    if confusion is not None:
        result.update(matched_iou(confusion))
    return result


def chain_segmentations(links: int = NUM_PARTS):
    """Every way to cut the arm's chain of links (part ids 1..links) into contiguous rigid
    bodies: 2^(links-1) lists of groups, from one body to one body per link."""
    for cuts in itertools.product((False, True), repeat=links - 1):
        groups = [[1]]
        for part, cut in enumerate(cuts, start=2):
            groups.append([part]) if cut else groups[-1].append(part)
        yield groups


def _rigid_fit(p: np.ndarray, q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The weighted least-squares rigid motion of points p (N, 3) onto q: p's flow under it."""
    w = w / w.sum()
    cp, cq = w @ p, w @ q
    # Kabsch: the rotation is the one nearest the transposed weighted cross-covariance.
    rotation = se3.nearest_rotation((((p - cp) * w[:, None]).T @ (q - cq)).T)
    return (p - cp) @ rotation.T + cq - p


def segmentation_floor(dataset, pairs: int = 400, seed: int = 0, alpha: float = 0.5,
                       beta: float = 0.01, motion_threshold: float = 2.5e-3,
                       min_moving: int = 100) -> list[dict]:
    """How much the losses ask for each split of the arm: per chain segmentation
    (``chain_segmentations``), the flow error (Table I's measure) and the normalised 3D loss
    (the trainer's, with its alpha, beta, threshold) of the best rigid motion of each body,
    fitted to the true flow on the test pairs. A perfect SE3-Net with that segmentation
    does no better; one body per link gives zero. Weights 1 / (alpha |f| + beta), as the
    loss's denominator."""
    rng = np.random.default_rng(seed)
    indices = rng.choice(len(dataset), size=min(pairs, len(dataset)), replace=False)
    bodies = {(a, b) for a in range(1, NUM_PARTS + 1) for b in range(a, NUM_PARTS + 1)}
    err = {g: 0.0 for g in bodies}  # Table I's pooled cm^2 of the body's pixels
    loss = {g: 0.0 for g in bodies}  # sum over pairs of the body's share of the 3D loss
    moving_total = 0
    for i in indices:
        item = dataset[int(i)]
        points = item["points"].numpy().reshape(3, -1).T
        flow = item["flow"].numpy().reshape(3, -1).T
        parts = item["parts"].numpy().ravel()
        valid = points[:, 2] > 0
        visible = item["visible"].numpy().ravel()
        moves = np.abs(flow).sum(1)
        moving_total += int((moves > 1e-3)[valid].sum())
        n = max(int(((moves > motion_threshold) & visible).sum()), min_moving)
        for a, b in bodies:
            sel = valid & (parts >= a) & (parts <= b)
            if sel.sum() < 3:
                continue
            denominator = alpha * np.abs(flow[sel]) + beta
            fitted = _rigid_fit(points[sel], points[sel] + flow[sel],
                                1.0 / denominator.mean(1))
            residual = fitted - flow[sel]
            err[a, b] += float(((residual * 100) ** 2).sum())
            loss[a, b] += float((residual ** 2 / denominator).sum(1)[visible[sel]].sum()) / n
    rows = []
    for groups in chain_segmentations():
        spans = [(g[0], g[-1]) for g in groups]
        rows.append({"bodies": len(groups),
                     "split": " | ".join(" ".join(PART_NAMES[p - 1] for p in g) for g in groups),
                     "flow_error": sum(err[s] for s in spans) / max(moving_total, 1),
                     "loss_3d": sum(loss[s] for s in spans) / len(indices)})
    return rows


def segmentation_floor_markdown(rows: list[dict], zero_flow_error: float | None = None) -> str:
    """Per number of bodies, the split of the chain the losses favour and its floor."""
    lines = ["| bodies | best split of the chain | flow error floor (cm^2) | 3D loss floor |"
             + (" share of zero flow |" if zero_flow_error else ""),
             "|---|---|---|---|" + ("---|" if zero_flow_error else "")]
    for k in sorted({r["bodies"] for r in rows}):
        best = min((r for r in rows if r["bodies"] == k), key=lambda r: r["loss_3d"])
        share = f" {best['flow_error'] / zero_flow_error:.3f} |" if zero_flow_error else ""
        lines.append(f"| {k} | {best['split']} | {best['flow_error']:.4f} | "
                     f"{best['loss_3d']:.5f} |{share}")
    return "\n".join(lines) + "\n"


def matched_iou(confusion: np.ndarray) -> dict:
    """Mean IoU over the true parts (background and 7 links) after the Hungarian matching of
    predicted channels (rows) to true parts (columns) that maximises the total IoU."""
    inter = confusion.astype(float)
    union = confusion.sum(1, keepdims=True) + confusion.sum(0, keepdims=True) - inter
    iou = np.where(union > 0, inter / np.maximum(union, 1), 0.0)
    rows, cols = linear_sum_assignment(-iou)
    per_part = np.zeros(confusion.shape[1])
    per_part[cols] = iou[rows, cols]
    return {"mean_iou": float(per_part.mean()), "arm_mean_iou": float(per_part[1:].mean()),
            "part_iou": per_part.round(3).tolist(),
            "matching": [[int(r), int(c)] for r, c in zip(rows, cols)]}


@torch.no_grad()
def drift(model, dataset, starts: int = 20, steps: int = MAX_DRIFT_STEPS, seed: int = 0) -> dict:
    """Mean ||P_{t+ns} - (prod of n predicted deltas) P_t|| (3x4 entries, RMS) per n."""
    rng = np.random.default_rng(seed)
    s = dataset.step
    curves = []
    for index in rng.permutation(len(dataset)):
        if len(curves) == starts:
            break
        key, t = dataset.locate(int(index))
        chain = [int(index) + k * s for k in range(steps)]
        if chain[-1] >= len(dataset) or dataset.locate(chain[-1])[0] != key:
            continue
        items = [dataset[i] for i in chain]
        batch = collate(items)
        points = torch.cat([batch["points"], batch["next_points"][-1:]])
        q = torch.cat([batch["joint_angles"], batch["next_joint_angles"][-1:]])
        poses = model.poses(points, q if model.config.joint_angles else None)
        composed = poses[:1]
        errors = []
        for k, it in enumerate(items):
            composed = se3_torch.compose(model.transition(composed, it["control"][None]),
                                         composed)
            errors.append(float((composed - poses[k + 1:k + 2]).square().mean().sqrt()))
        curves.append(errors)
    if not curves:
        return {}
    mean = np.mean(curves, axis=0)
    spread = float(_pose_vectors(poses).std(0).mean())
    return {"drift_rms": mean.round(6).tolist(), "drift_rms_30": float(mean[-1]),
            "drift_over_pose_spread_30": float(mean[-1] / max(spread, 1e-12)),
            "drift_starts": len(curves)}


def link_pose_accuracy(sample: dict) -> dict:
    """Mean rotation (degrees) and translation (cm) error of pose channel k against link
    k's true camera-frame pose, per link s0..w2 (meaningful for link-pose grounded models),
    over a ``pose_sample``."""
    rotation, translation = zip(*(losses.link_pose_distances(P, b["poses"])
                                  for b, P in zip(sample["batches"], sample["poses"])))
    return {"link_rotation_error_deg": [round(v, 2) for v in torch.cat(rotation).mean(0).tolist()],
            "link_translation_error_cm": [round(v, 2) for v in
                                          torch.cat(translation).mean(0).tolist()]}


@torch.no_grad()
def input_shares(model, sample: dict) -> dict:
    """What a +JA model's poses rest on, over a ``pose_sample``. For frames i paired with
    other frames j: the pose change when only the depth image is swapped for frame j's (the
    depth share) or only the joint angles (the joint-angle share), each over the change
    when both are swapped; arm channels only (the background channel is left out). A
    depth-only model has depth share 1 and joint-angle share 0 by construction."""
    if not model.config.joint_angles:
        return {"depth_share": 1.0, "joint_angle_share": 0.0}

    def arm(poses):
        return poses[:, 1:].flatten(1).double()

    both = depth = joints = 0.0
    for batch, poses in zip(sample["batches"], sample["poses"]):
        x, q = batch["points"], batch["joint_angles"]
        perm = torch.roll(torch.arange(len(x)), 1)  # pair each frame with another
        base = arm(poses)
        both += (arm(model.poses(x[perm], q[perm])) - base).norm(dim=1).sum().item()
        depth += (arm(model.poses(x[perm], q)) - base).norm(dim=1).sum().item()
        joints += (arm(model.poses(x, q[perm])) - base).norm(dim=1).sum().item()
    return {"depth_share": depth / both, "joint_angle_share": joints / both}


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    return float(spearmanr(a, b).statistic)


def pose_joint_correlation(sample: dict, pairs: int = 3000) -> dict:
    """Spearman correlation of pose-space and joint-space distances over random pairs of
    a ``pose_sample``'s frames, learned beside true poses."""
    rng = sample["rng"]
    learned = np.concatenate([_pose_vectors(P) for P in sample["poses"]])
    true = np.concatenate([b["poses"][:, :, :3, :].flatten(1).double().numpy()
                           for b in sample["batches"]])
    q = np.concatenate([b["joint_angles"].double().numpy() for b in sample["batches"]])
    i, j = rng.integers(0, len(q), (2, pairs))
    keep = i != j
    i, j = i[keep], j[keep]
    dq = np.linalg.norm(q[i] - q[j], axis=1)
    rho_learned = spearman(np.linalg.norm(learned[i] - learned[j], axis=1), dq)
    rho_true = spearman(np.linalg.norm(true[i] - true[j], axis=1), dq)
    return {"spearman_pose_joint": rho_learned, "spearman_true_pose_joint": rho_true,
            "spearman_ratio": rho_learned / rho_true if rho_true else float("nan"),
            "pose_spread_learned": float(learned.std(0).mean()),
            "pose_spread_true": float(true.std(0).mean()),
            "pose_variance_min_channel": float(learned.reshape(len(learned), -1, 12)
                                               .var(0).sum(-1).min())}


@torch.no_grad()
def joint_sensitivity(model, station_config, spreads: dict, configurations: int = 10,
                      delta_deg: float = 3.0, seed: int = 0) -> dict:
    """Median over configurations of (learned pose change / learned spread) over (true
    pose change / true spread) for +-delta on one joint alone, rendered by the station."""
    station = make_station(station_config)
    context = station.CreateDefaultContext()
    lower, upper = joint_limits(station)
    qs = sample_configurations(station_config.sampling, lower, upper, configurations,
                               np.random.default_rng(seed))

    def observe(q):
        set_arm_positions(station, context, np.clip(q, lower, upper))
        points = torch.from_numpy(station.GetOutputPort("camera.point_cloud_image")
                                  .Eval(context).copy())[None]
        qt = torch.as_tensor(q, dtype=torch.float32)[None]
        learned = _pose_vectors(model.poses(points, qt if model.config.joint_angles else None))
        true = station.GetOutputPort("baxter.link_poses_in_camera").Eval(context)[:, :3, :]
        return learned[0], true.ravel()

    d = np.radians(delta_deg)
    ratios = np.zeros((configurations, NUM_JOINTS))
    for c, q in enumerate(qs):
        for j in range(NUM_JOINTS):
            plus, minus = q.copy(), q.copy()
            plus[j] += d
            minus[j] -= d
            (lp, tp), (lm, tm) = observe(plus), observe(minus)
            learned = np.linalg.norm(lp - lm) / spreads["pose_spread_learned"]
            true = np.linalg.norm(tp - tm) / spreads["pose_spread_true"]
            ratios[c, j] = learned / max(true, 1e-12)
    return {"sensitivity": np.median(ratios, axis=0).round(3).tolist()}


def mask_figure(models: dict, dataset, path: Path, index: int = 0) -> None:
    """Paper Fig. 4: depth, true parts and each model's masks for one test frame.

    ``models``: name -> (model, matching), where matching pairs mask channels with the
    true parts they were matched to on the test set (``matched_iou``); each channel is
    drawn in its part's colour (unmatched channels as background)."""
    import matplotlib  # only for this figure: pyplot is slow to import

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    item = dataset[index]
    batch = {k: v[None] for k, v in item.items()}
    with_masks = {}
    with torch.no_grad():
        for name, (model, matching) in models.items():
            out = model(batch)
            if "masks" in out:
                part_of = np.zeros(out["masks"].shape[1], np.int64)
                for channel, part in matching:
                    part_of[channel] = part
                with_masks[name] = part_of[out["masks"][0].argmax(0).numpy()]
    cols = 2 + len(with_masks)
    fig, axes = plt.subplots(1, cols, figsize=(3 * cols, 2.8))
    depth = item["points"][2].numpy()
    axes[0].imshow(np.where(depth > 0, depth, np.nan), cmap="viridis")
    axes[0].set_title("depth")
    axes[1].imshow(part_image_rgb(item["parts"].numpy()))
    axes[1].set_title("true parts")
    for ax, (name, masks) in zip(axes[2:], with_masks.items()):
        ax.imshow(part_image_rgb(masks))
        ax.set_title(f"{name} masks")
    for ax in axes:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def evaluate_checkpoint(path, model, checkpoint: dict, dataset, test_set: str,
                        station_config, pairs: int = 800,
                        sensitivity_configurations: int = 10) -> dict:
    """Every measure of the model of checkpoint ``path`` on one test set, as a row."""
    row = {"model": checkpoint["model_config"]["kind"], "checkpoint": str(path),
           "test_set": test_set,
           "iteration": checkpoint.get("iteration"),
           "privileged_labels": privileged_labels(checkpoint["train_config"],
                                                  checkpoint["model_config"]["kind"])}
    row.update(prediction_metrics(model, dataset, pairs))
    if hasattr(model, "poses"):
        sample = pose_sample(model, dataset)
        row.update(pose_joint_correlation(sample))
        row.update(drift(model, dataset))
        row.update(input_shares(model, sample))
        if checkpoint["train_config"].get("link_pose_weight"):
            row.update(link_pose_accuracy(sample))
        if test_set == "clean":
            row.update(joint_sensitivity(model, station_config, row,
                                         configurations=sensitivity_configurations))
    return row


TABLE_FIELDS = ["model", "test_set", "iteration", "flow_error", "zero_flow_error",
                "zero_flow_ratio", "mean_iou", "spearman_pose_joint", "spearman_true_pose_joint",
                "spearman_ratio", "drift_over_pose_spread_30", "sensitivity", "depth_share",
                "joint_angle_share", "link_rotation_error_deg", "link_translation_error_cm"]


def evaluate(checkpoints: list[str], test_sets: dict, station_config, out_dir,
             pairs: int = 800, sensitivity_configurations: int = 10) -> list[dict]:
    """Runs every measure for every checkpoint on every test set; writes CSV, markdown,
    JSON and the mask figure to ``out_dir``, each atomically (``files.write_atomically``:
    a full disk is a ``WriteError`` and leaves no half-written file; each row is printed as
    it is measured). The joint sensitivity renders 14 images for each of
    ``sensitivity_configurations`` configurations. (The pose resolution near a
    development set's goals, as the servo encodes: ``experiments.encoder_resolution``.)"""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows, loaded = [], {}
    for name, root in test_sets.items():
        dataset = FramePairDataset(root, split="test")
        for path in checkpoints:
            model, checkpoint = load_model(path, resolution=dataset.resolution,
                                           intrinsics=dataset.intrinsics)
            row = evaluate_checkpoint(path, model, checkpoint, dataset, name, station_config,
                                      pairs, sensitivity_configurations)
            if name == "clean" and "matching" in row:
                loaded[Path(path).stem] = (model, row["matching"])
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "drift_rms"}), flush=True)
        if name == "clean" and loaded:
            mask_figure(loaded, dataset, out / "masks.png")
        if name == "clean":
            floor = segmentation_floor(dataset, pairs=pairs // 2)
            write_atomically(out / "segmentation_floor.json", json.dumps(floor, indent=1))
            zero = next(r["zero_flow_error"] for r in rows if r["test_set"] == name)
            write_atomically(out / "segmentation_floor.md",
                             segmentation_floor_markdown(floor, zero))
    write_atomically(out / "evaluation.json", json.dumps(rows, indent=1))
    table = io.StringIO(newline="")
    writer = csv.DictWriter(table, fieldnames=TABLE_FIELDS, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    write_atomically(out / "prediction_table.csv", table.getvalue())
    write_atomically(out / "prediction_table.md", prediction_table_markdown(rows))
    write_atomically(out / "table_one.md", table_one_markdown(rows))
    return rows


def prediction_table_markdown(rows: list[dict]) -> str:
    """Every measure of ``evaluate``'s rows, one line per checkpoint and test set."""
    lines = ["| model | test set | flow error (cm^2/moving px) | zero flow | ratio | mean IoU |"
             " Spearman (learned / true) | sensitivity s0..w2 | depth / joint-angle share |"
             " link rotation error s0..w2 (deg) | link translation error s0..w2 (cm) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        sens = " ".join(f"{v:.2f}" for v in r.get("sensitivity", [])) or "-"
        rho = (f"{r['spearman_pose_joint']:.2f} / {r['spearman_true_pose_joint']:.2f}"
               if "spearman_pose_joint" in r else "-")
        iou = f"{r['mean_iou']:.2f}" if "mean_iou" in r else "-"
        shares = (f"{r['depth_share']:.2f} / {r['joint_angle_share']:.2f}"
                  if "depth_share" in r else "-")
        rot = " ".join(f"{v:.1f}" for v in r.get("link_rotation_error_deg", [])) or "-"
        trans = " ".join(f"{v:.1f}" for v in r.get("link_translation_error_cm", [])) or "-"
        lines.append(f"| {r['model']} | {r['test_set']} | {r['flow_error']:.3f} | "
                     f"{r['zero_flow_error']:.3f} | {r['zero_flow_ratio']:.1f}x | {iou} | "
                     f"{rho} | {sens} | {shares} | {rot} | {trans} |")
    return "\n".join(lines) + "\n"


def table_one_markdown(rows: list[dict]) -> str:
    """The paper's Table I from ``evaluate``'s rows: one line per checkpoint, each test
    set's flow error beside the zero-flow predictor's, and the paper's numbers."""
    sets = list(dict.fromkeys(r["test_set"] for r in rows))
    by_checkpoint: dict[str, dict] = {}
    for r in rows:
        by_checkpoint.setdefault(r["checkpoint"], {})[r["test_set"]] = r
    head = "| model | checkpoint | iterations | labels beyond the paper's |" + "".join(
        f" {s}: flow error | zero flow | ratio |" for s in sets) + " paper sim / real |"
    lines = [head, "|" + "---|" * (4 + 3 * len(sets) + 1)]
    for path, per_set in by_checkpoint.items():
        first = next(iter(per_set.values()))
        cells = [first["model"], f"`{Path(path).name}`", str(first["iteration"]),
                 first["privileged_labels"]]
        for s in sets:
            r = per_set.get(s)
            cells += ([f"{r['flow_error']:.3f}", f"{r['zero_flow_error']:.3f}",
                       f"{r['zero_flow_ratio']:.1f}x"] if r else ["-", "-", "-"])
        paper = PAPER_FLOW_ERROR.get(first["model"])
        cells.append(f"{paper[0]} / {paper[1]}" if paper else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"

