"""Evaluation: matched IoU, and the whole evaluate() on a tiny real collection."""

import json

import numpy as np
import pytest
from synthetic_data import tiny_config

from sepn_drake.data.collection import collect
from sepn_drake.learning.evaluation import evaluate, matched_iou


def test_matched_iou_is_invariant_to_channel_order():
    rng = np.random.default_rng(0)
    confusion = np.diag(rng.integers(50, 100, 8)) + rng.integers(0, 5, (8, 8))
    order = rng.permutation(8)
    shuffled = confusion[order]
    assert matched_iou(confusion)["mean_iou"] == pytest.approx(matched_iou(shuffled)["mean_iou"])
    # The matching pairs each shuffled channel with the part it came from.
    assert sorted(matched_iou(shuffled)["matching"]) == sorted(
        [[i, int(order[i])] for i in range(8)])
    assert matched_iou(confusion)["mean_iou"] > 0.6
    merged = np.zeros((8, 8), int)
    merged[0, :] = 100  # one channel owns everything: only one part can match it
    assert matched_iou(merged)["mean_iou"] < 0.2


def test_evaluate_writes_the_table_and_diagnostics(sim_config, tmp_path):
    from sepn_drake.data.dataset import FramePairDataset
    from sepn_drake.learning.models import ModelConfig
    from sepn_drake.learning.train_config import TrainConfig
    from sepn_drake.learning.training import train

    # One ray a pixel and no noisy copy: the sensor path is tested in tests/data; here the
    # evaluation is, on a collection made quickly.
    config = tiny_config(sim_config, frames=24, trajectories=8, seed=3)
    data = tmp_path / "data"
    collect(config, data, 192, show_progress=False)
    train_config = TrainConfig(model=ModelConfig(kind="sepn", height=60, width=80),
                               iterations=2, batch_size=2, val_every=2, val_batches=1,
                               checkpoint_every=2, log_every=1, threads=1)
    train(train_config, FramePairDataset(data, "train"), FramePairDataset(data, "val"),
          tmp_path / "run", progress=False)
    rows = evaluate([str(tmp_path / "run" / "best.pt")], {"clean": str(data)}, config,
                    tmp_path / "eval", pairs=16, sensitivity_configurations=2)
    (row,) = rows
    for key in ("flow_error", "zero_flow_error", "mean_iou", "spearman_pose_joint",
                "spearman_true_pose_joint", "sensitivity"):
        assert key in row, key
    assert len(row["sensitivity"]) == 7
    assert (tmp_path / "eval" / "masks.png").stat().st_size > 0
    assert "| sepn | clean |" in (tmp_path / "eval" / "prediction_table.md").read_text()
    assert json.loads((tmp_path / "eval" / "evaluation.json").read_text())[0]["model"] == "sepn"
    assert row["zero_flow_ratio"] == pytest.approx(row["zero_flow_error"] / row["flow_error"])
    assert 0 <= row["mean_iou"] <= 1
    table = (tmp_path / "eval" / "table_one.md").read_text()
    assert f"{row['flow_error']:.3f}" in table and "0.044 / 0.234" in table
    # One ray a pixel: every pixel moves with its link, so one body per link fits exactly.
    floor = json.loads((tmp_path / "eval" / "segmentation_floor.json").read_text())
    assert len(floor) == 64 and "| 7 |" in (tmp_path / "eval" / "segmentation_floor.md").read_text()
    per_link = next(r for r in floor if r["bodies"] == 7)
    whole = next(r for r in floor if r["bodies"] == 1)
    assert per_link["flow_error"] < 1e-6 and whole["flow_error"] >= per_link["flow_error"]


def test_segmentation_floor_is_zero_only_where_each_moving_block_is_its_own_body():
    from synthetic_data import SyntheticPairs

    from sepn_drake.learning.evaluation import chain_segmentations, segmentation_floor

    assert len(list(chain_segmentations())) == 64
    rows = segmentation_floor(SyntheticPairs(6), pairs=6)
    for r in rows:  # blocks 1, 2, 3 move independently: s0, s1 and e0 in the names
        bodies = [set(b.split()) for b in r["split"].split(" | ")]
        separate = all(sum(name in b for name in ("s0", "s1", "e0")) <= 1 for b in bodies)
        assert (r["flow_error"] < 1e-8) == separate, r
        assert (r["loss_3d"] < 1e-10) == separate, r


def test_table_one_puts_test_sets_side_by_side_and_names_the_labels_used():
    from sepn_drake.learning.evaluation import privileged_labels, table_one_markdown

    rows = [{"model": m, "checkpoint": f"runs/{m}/best.pt", "test_set": s, "iteration": 6000,
             "privileged_labels": privileged_labels(tc, m), "flow_error": e,
             "zero_flow_error": 2.0, "zero_flow_ratio": 2.0 / e}
            for m, tc in (("flow", {"link_pose_weight": 1.0}), ("sepn", {"link_pose_weight": 1.0}))
            for s, e in (("clean", 0.4), ("noisy", 1.0))]
    lines = table_one_markdown(rows).splitlines()
    assert len(lines) == 4 and "clean: flow error" in lines[0] and "noisy: flow error" in lines[0]
    assert "| flow | `best.pt` | 6000 | none | 0.400 | 2.000 | 5.0x | 1.000 | 2.000 | 2.0x |" \
        " 0.035 / 0.228 |" == lines[2]
    assert "| link poses |" in lines[3]


def test_pose_resolution_rows_rank_checkpoints_on_a_development_set(sim_config, tmp_path):
    """The pose resolution near a development set's goals, as the servo encodes: the true
    poses' row first, then each SE3-Pose-Net's."""
    from sepn_drake.config import MODELS_DIR

    tasks = tmp_path / "dev.yaml"
    tasks.write_text("tasks:\n- start: [0.75, -0.3, 0.0, 1.3, 0.0, 0.5, 0.0]\n"
                     "  goal: [0.8, -0.25, 0.1, 1.2, 0.1, 0.4, 0.0]\n")
    from sepn_drake.experiments import encoder_resolution

    rows = encoder_resolution.resolution_rows(
        [str(MODELS_DIR / "checkpoints" / "sepn_cpu_60x80.pt")], sim_config, tasks, samples=16,
        readout_samples=24)
    assert [r["model"] for r in rows] == ["true link poses", "60x80 depth pixels (read-out only)",
                                          "sepn"]
    true, pixels, sepn = rows
    assert true["worst_rms_deg"] < 0.05 and len(sepn["rms_deg"]) == 6
    assert sepn["worst_rms_deg"] > true["worst_rms_deg"]
    # The true poses are linear at a degree: every joint's slope stands far above the fit's
    # residual; a learned encoder's is bumpier.
    assert min(true["slope_over_residual"]) > 5
    assert min(true["slope_over_residual"]) > min(sepn["slope_over_residual"])
    assert len(pixels["readout_rms_deg"]["rms_deg"]) == 6
    table = encoder_resolution.resolution_markdown(rows).splitlines()
    assert table[2].startswith("| true link poses | `-` | - |") and "| sepn | `sepn_cpu" in table[4]
