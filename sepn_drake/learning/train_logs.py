"""Rank 0's training logs: ``train_log.csv`` and ``val_log.csv`` (``CsvLog``), TensorBoard
events where tensorboard is installed, and the per-part gradient norms of the train log."""

import csv
import io
import os
from pathlib import Path

import torch

from ..config import NUM_JOINTS
from ..files import WriteError, write_atomically
from .pose_resolution import CONTROLLED_JOINTS

LOSS_FIELDS = ["loss", "loss_3d", "loss_pose", "loss_ground", "loss_link", "loss_diff",
               "loss_mask", "loss_relative", "loss_metric"]


def gradient_groups(model) -> dict[str, list]:
    """The model's parameters by part (encoder, decoders, heads, and each embedding of the
    vector inputs), for the training log's gradient norms: a part whose norm falls to ~0
    has stopped learning (studies/table1: the baselines' control paths)."""
    groups: dict[str, list] = {}
    for name, p in model.named_parameters():
        parts = name.split(".")
        nested = parts[0] in ("inputs", "pose_inputs", "transition")
        groups.setdefault(".".join(parts[:2] if nested else parts[:1]), []).append(p)
    return groups


def gradient_norms(groups: dict[str, list]) -> dict[str, float]:
    """{"grad_<part>": L2 norm of that part's gradients} after a backward pass."""
    return {f"grad_{k}": torch.linalg.vector_norm(torch.stack(
        [p.grad.detach().float().norm() for p in ps if p.grad is not None] or
        [torch.zeros(())])).item() for k, ps in groups.items()}


class CsvLog:
    """A CSV file of rows keyed by "iteration"; on resume, rows after ``keep_until`` (written
    after the checkpoint being resumed) are dropped. A failed write (a full disk) is a
    ``WriteError`` naming the file, which keeps every whole row it had and no torn one."""

    def __init__(self, path: Path, fields: list[str], keep_until: int | None):
        self.path, self.fields = path, fields
        rows = []
        if keep_until is not None and path.exists():
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if int(r["iteration"]) <= keep_until]
        text = io.StringIO(newline="")
        writer = csv.DictWriter(text, fields)
        writer.writeheader()
        writer.writerows(rows)
        write_atomically(path, text.getvalue())

    def write(self, row: dict) -> None:
        size = self.path.stat().st_size
        try:
            with open(self.path, "a", newline="") as f:
                csv.DictWriter(f, self.fields, restval="", extrasaction="ignore").writerow(row)
        except OSError as e:
            os.truncate(self.path, size)  # the part of the row that was written
            raise WriteError(e.errno, e.strerror or str(e), str(self.path)) from e


def tensorboard_writer(out_dir: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        print("tensorboard is not installed: logging to CSV only")
        return None
    return SummaryWriter(str(out_dir / "tensorboard"))


class TrainLogs:
    """Rank 0's train and validation logs: CSV, plus TensorBoard where it is installed. On
    resume, rows after the resumed checkpoint are dropped."""

    def __init__(self, out_dir: Path, num_parts: int, groups: dict, start: int):
        train_fields = (["iteration", *LOSS_FIELDS, "lr", "seconds", "data_wait_fraction"]
                        + [f"grad_{k}" for k in groups])
        val_fields = (["iteration", *LOSS_FIELDS, "flow_error", "zero_flow_error",
                       "pose_var_min", "transition_skill", "masks_used"]
                      + [f"pose_var_{k}" for k in range(num_parts)]
                      + ["link_trans_cm"]
                      + [f"link_rot_deg_{j}" for j in range(1, NUM_JOINTS + 1)]
                      + ["pose_resolution_deg", "pose_resolution_worst_deg",
                         "pose_linear_share"]
                      + [f"pose_rms_deg_{j}" for j in range(CONTROLLED_JOINTS)])
        keep = start if start > 0 else None
        self.train = CsvLog(out_dir / "train_log.csv", train_fields, keep)
        self.val = CsvLog(out_dir / "val_log.csv", val_fields, keep)
        self.board = tensorboard_writer(out_dir)

    def train_row(self, row: dict, grads: dict) -> None:
        """A training row (its loss terms already floats) to the CSV and TensorBoard."""
        self.train.write(row)
        if self.board:
            for k in LOSS_FIELDS:
                if k in row:
                    self.board.add_scalar(f"train/{k}", row[k], row["iteration"])
            for k, v in grads.items():
                self.board.add_scalar(f"gradients/{k.removeprefix('grad_')}", v,
                                      row["iteration"])

    def val_row(self, iteration: int, metrics: dict) -> None:
        self.val.write({"iteration": iteration, **metrics})
        if self.board:
            for k, v in metrics.items():
                self.board.add_scalar(f"val/{k}", v, iteration)

    def close(self) -> None:
        if self.board:
            self.board.close()
