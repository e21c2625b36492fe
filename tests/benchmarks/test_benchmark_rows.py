"""Benchmark rows of issue 20: the roofline fields (FLOPs per pass, achieved rate, share of
the peak) and the closed loop's per-part breakdown."""

import json

import pytest
import torch

from sepn_drake.benchmarks import roofline
from sepn_drake.benchmarks import run as benchmark_run
from sepn_drake.benchmarks.models import _batch, _model
from sepn_drake.learning.models import ModelConfig
from sepn_drake.learning.train_config import TrainConfig
from sepn_drake.learning.training import compute_losses


def test_encoder_row_has_consistent_roofline_fields(tmp_path):
    out = tmp_path / "bench.json"
    benchmark_run.main(["--quick", "--only", "encode_ms_sepn_60x80", "--json", str(out)])
    results = json.loads(out.read_text())
    ms = results["results"]["encode_ms_sepn_60x80"]
    f = results["roofline"]["encode_ms_sepn_60x80"]
    peak = results["peaks"]["fp32_1thread"]  # measured in the same run, at the row's threads
    assert f["flops"] == roofline.pose_flops("narrow", 60, 80)
    assert 1e7 < f["flops"] < 1e8  # the narrow 60x80 pose pass: ~0.046 GFLOP
    # GFLOP/s = FLOPs / time; share = GFLOP/s / peak (the better of matmul and conv).
    assert f["gflops_per_s"] == pytest.approx(f["flops"] / 1e9 / (ms * 1e-3), rel=1e-3)
    assert peak["peak"] == max(peak["matmul"], peak["conv3x3"]) > 0
    assert (f["peak_gflops_per_s"], f["peak_precision"], f["threads"]) == \
        (peak["peak"], "fp32", 1)
    assert f["share_of_peak"] == pytest.approx(f["gflops_per_s"] / peak["peak"], rel=1e-3)


def test_every_encoder_and_training_row_counts_its_flops():
    table = benchmark_run.benchmarks(quick=True)
    timed = [n for n in table if n.startswith(("encode_ms_", "train_step_ms_"))]
    assert len(timed) >= 8
    assert all(table[n].flops is not None and table[n].threads == 1 for n in timed), timed
    assert {"peak_gflops_matmul_fp32", "peak_gflops_conv3x3_fp32"} <= set(table)


def test_train_step_flops_extrapolate_exactly_in_the_batch():
    """Counted at batches 1 and 2 and extrapolated; a direct count at batch 3 agrees."""
    config = TrainConfig(model=ModelConfig(kind="sepn", channels="narrow", height=60,
                                           width=80))
    model = _model("sepn", "narrow", 60, 80, False).train()
    batch = _batch(3, 60, 80, False)
    direct = roofline.count_flops(
        lambda: compute_losses(model(batch), batch, config)["loss"].backward())
    assert roofline.train_step_flops("sepn", "narrow", 60, 80, 3) == direct
    # Forward + backward: about 3x the forward's products, on 2 x batch frames' encoder.
    with torch.no_grad():
        forward = roofline.count_flops(lambda: model(batch))
    assert 2.0 < direct / forward < 3.5


def test_closed_loop_breakdown_rows_add_up(tmp_path):
    out = tmp_path / "bench.json"
    res = "240x320_to_60x80"
    parts = [f"loop_ms_{p}_{res}" for p in ("simulate", "render", "resize", "encoder",
                                             "controller", "total")]
    rates = [f"{n}_{res}" for n in ("loop_hz", "sensor_control_hz", "real_camera_control_hz")]
    benchmark_run.main(["--quick", "--only", *parts, *rates, "--json", str(out)])
    r = json.loads(out.read_text())["results"]
    assert all(r[p] > 0 for p in parts)
    assert r[f"loop_hz_{res}"] == pytest.approx(1000 / r[f"loop_ms_total_{res}"], rel=1e-2)
    # The loop without simulation, and without rendering too, runs faster than the whole.
    assert r[f"loop_hz_{res}"] < r[f"sensor_control_hz_{res}"] < r[f"real_camera_control_hz_{res}"]


def test_the_loop_while_the_finisher_moves_names_its_share(tmp_path):
    """The own-moves loop rows: the parts add up to the period, the rate is its inverse,
    and a period that fits the read-out is timed."""
    out = tmp_path / "bench.json"
    res = "240x320_to_60x80_own_moves"
    parts = [f"loop_ms_{p}_{res}" for p in ("simulate", "render", "resize", "own_moves")]
    benchmark_run.main(["--quick", "--only", *parts, f"loop_ms_total_{res}",
                        f"loop_ms_fit_{res}", f"loop_hz_{res.replace('_own_moves', '')}"
                        "_own_moves", "--json", str(out)])
    results = json.loads(out.read_text())
    r = results["results"]
    assert sum(r[p] for p in parts) == pytest.approx(r[f"loop_ms_total_{res}"], abs=5e-3)
    assert r["loop_hz_240x320_to_60x80_own_moves"] == pytest.approx(
        1000 / r[f"loop_ms_total_{res}"], rel=1e-3)  # the results are rounded
    assert r[f"loop_ms_fit_{res}"] > 0  # the quick run's 90 periods hold a round's end
    assert "of the mean period" in results["notes"]["loop_hz_240x320_to_60x80_own_moves"]
