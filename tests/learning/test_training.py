import csv
import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from scripts_in_process import run_script
from synthetic_data import SyntheticPairs

from sepn_drake.config import REPO_ROOT as REPO
from sepn_drake.data.dataset import collate
from sepn_drake.learning.checkpoints import CheckpointMismatch, load_checkpoint, load_model
from sepn_drake.learning.models import ModelConfig, build_model
from sepn_drake.learning.train_config import TrainConfig, load_train_config
from sepn_drake.learning.training import IterationBatches, TrainingDiverged, compute_losses, train


def tiny_config(kind="sepn", **kw) -> TrainConfig:
    # 1 thread: OpenMP threads competing with other processes for the cores run far slower.
    base = dict(model=ModelConfig(kind=kind, height=32, width=32), iterations=6, batch_size=4,
                learning_rate=1e-3, val_every=3, val_batches=2, checkpoint_every=2,
                log_every=1, min_moving=10, threads=1)
    return TrainConfig(**{**base, **kw})


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_iteration_batches_depend_on_iteration_only():
    full = list(IterationBatches(10, 3, seed=1, start=0, stop=8))
    assert full[5:] == list(IterationBatches(10, 3, seed=1, start=5, stop=8))
    assert sorted(sum(full[:3], [])) == sorted(set(sum(full[:3], [])))  # an epoch: no repeats
    assert full[:3] != full[3:6]  # a fresh permutation each epoch
    ranks = [list(IterationBatches(12, 3, seed=1, start=0, stop=2, rank=r, world=2))
             for r in (0, 1)]
    assert not set(ranks[0][0]) & set(ranks[1][0])
    with pytest.raises(ValueError, match="fewer than one batch"):
        IterationBatches(5, 3, seed=0, start=0, stop=1, world=2)


def test_adam_l2_kills_a_weakly_driven_layer_adamw_does_not():
    # Why the default is AdamW: with L2 inside Adam, a layer whose loss gradient is tiny
    # shrinks by ~lr per step; decoupled decay leaves it (nearly) as it was.
    kept = {}
    for name in ("adam", "adamw"):
        w = torch.nn.Parameter(torch.full((10,), 0.05))
        opt = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW}[name](
            [w], lr=1e-3, weight_decay=1e-4)
        for _ in range(100):
            opt.zero_grad()
            (0.0 * w).sum().backward()  # no loss gradient: only the decay acts
            opt.step()
        kept[name] = w.abs().mean().item()
    assert kept["adam"] < 0.001 and kept["adamw"] > 0.0499


def test_train_writes_self_describing_checkpoints(tmp_path):
    config = tiny_config("sepn_ja", grounding_weight=10.0)
    result = train(config, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path,
                   progress=False)
    assert result.iteration == 6
    for name in ("last.pt", "best.pt", "config.yaml", "train_log.csv", "val_log.csv"):
        assert (tmp_path / name).exists(), name
    assert load_train_config(tmp_path / "config.yaml") == config
    # Loading needs no flags: the checkpoint says what model it holds.
    model, ckpt = load_model(tmp_path / "last.pt")
    assert type(model).__name__ == "SE3PoseNet" and model.config.joint_angles
    assert ckpt["resolution"] == [32, 32] and ckpt["train_config"]["batch_size"] == 4
    assert ckpt["data"]["version"] == "synthetic-1"
    for a, b in zip(model.state_dict().values(), result.model.state_dict().values()):
        torch.testing.assert_close(a, b)
    # Another resolution or camera is refused, naming what differs.
    with pytest.raises(CheckpointMismatch, match="32x32, but this setting is 60x80"):
        load_model(tmp_path / "best.pt", resolution=(60, 80))
    other = dataclasses.replace(SyntheticPairs(1).intrinsics, fx=31.0)
    with pytest.raises(CheckpointMismatch, match="another camera: fx 30.0"):
        load_model(tmp_path / "best.pt", intrinsics=other)
    load_model(tmp_path / "best.pt", resolution=(32, 32), intrinsics=SyntheticPairs(1).intrinsics)
    last = read_csv(tmp_path / "train_log.csv")[-1]
    assert float(last["loss_ground"]) > 0
    # Each part's gradient norm is logged; the joint-angle embedding gets gradient.
    assert float(last["grad_pose_inputs.joints"]) > 0 and float(last["grad_encoder"]) > 0
    # Validation logs the pose-space diagnostics.
    val = read_csv(tmp_path / "val_log.csv")
    assert [r["iteration"] for r in val] == ["3", "6"]
    assert float(val[-1]["zero_flow_error"]) > 0
    assert float(val[-1]["pose_var_min"]) > 0  # scenes vary, so do the (untrained) poses
    assert float(val[-1]["pose_var_min"]) == min(float(val[-1][f"pose_var_{k}"]) for k in range(8))
    assert int(val[-1]["masks_used"]) >= 1


def test_link_pose_grounding_is_trained_and_reported(tmp_path):
    config = tiny_config("sepn", link_pose_weight=1.0, mask_label_weight=1.0, iterations=4,
                         val_every=2, consistency_trains_transition=True)
    train(config, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path, progress=False)
    rows = read_csv(tmp_path / "train_log.csv")
    assert all(float(r["loss_link"]) > 0 and float(r["loss_mask"]) > 0 for r in rows)
    val = read_csv(tmp_path / "val_log.csv")[-1]
    # per-link rotation errors (degrees) and a mean translation error (cm) against the truth
    rot = [float(val[f"link_rot_deg_{j}"]) for j in range(1, 8)]
    assert all(0 <= r <= 180 for r in rot) and float(val["link_trans_cm"]) > 0
    from sepn_drake.visualize import plot_training

    plot_training(tmp_path, tmp_path / "curves.png")  # the figure of docs/results.md
    assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_init_from_starts_from_a_checkpoint_and_refuses_another_model(tmp_path):
    first = tiny_config("sepn", iterations=2, val_every=2)
    train(first, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path / "a", progress=False)
    source = load_checkpoint(tmp_path / "a" / "last.pt")["model"]
    tuned = tiny_config("sepn", iterations=1, val_every=1, learning_rate=0.0,
                        weight_decay=0.0, init_from=str(tmp_path / "a" / "last.pt"))
    result = train(tuned, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path / "b",
                   progress=False)
    for k, v in result.model.state_dict().items():  # lr 0: the weights stay the source's
        if k.endswith("sharpen.iteration"):  # the sharpening schedule goes on from there
            assert v.item() == source[k].item() + 1
        elif "running" not in k and "num_batches" not in k:
            torch.testing.assert_close(v, source[k])
    other = tiny_config("flow", iterations=1, init_from=str(tmp_path / "a" / "last.pt"))
    with pytest.raises(CheckpointMismatch, match="init_from"):
        train(other, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path / "c",
              progress=False)


def test_grad_clip_bounds_the_gradient_before_the_step(tmp_path):
    # Clipped to 1e-12, Adam's epsilon (1e-8) dominates its denominator: the weights barely
    # move, where the unclipped run moves them by about the learning rate.
    def moved(clip, out):
        config = tiny_config("se3net_ja", iterations=2, val_every=2, grad_clip=clip)
        torch.manual_seed(0)
        start = build_model(config.model).state_dict()
        result = train(config, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path / out,
                       progress=False)
        end = result.model.state_dict()
        return max((end[k] - start[k]).abs().max().item() for k in start
                   if k.startswith("delta_head"))

    assert moved(0.0, "free") > 1e-4
    assert moved(1e-12, "clipped") < 1e-6
    with pytest.raises(ValueError, match="grad_clip"):
        tiny_config(grad_clip=-1.0).validate()


def test_interrupted_run_resumes_on_the_same_loss_curve(tmp_path):
    config = tiny_config("sepn")
    a = train(config, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path / "a",
              progress=False)
    # Crash while fetching the data of iteration 6, after the checkpoint at iteration 4.
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(config, SyntheticPairs(16, crash_after=5 * 4), SyntheticPairs(8, seed=1),
              tmp_path / "b", progress=False)
    assert load_checkpoint(tmp_path / "b" / "last.pt")["iteration"] == 4
    assert len(read_csv(tmp_path / "b" / "train_log.csv")) == 5
    b = train(config, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path / "b",
              progress=False)
    curve = [[r["iteration"], r["loss"], r["loss_pose"]]
             for r in read_csv(tmp_path / "a" / "train_log.csv")]
    resumed = [[r["iteration"], r["loss"], r["loss_pose"]]
               for r in read_csv(tmp_path / "b" / "train_log.csv")]
    assert resumed == curve and len(curve) == 6
    assert read_csv(tmp_path / "a" / "val_log.csv") == read_csv(tmp_path / "b" / "val_log.csv")
    for x, y in zip(a.model.state_dict().values(), b.model.state_dict().values()):
        assert torch.equal(x, y)
    # Resuming with other settings is refused; with more iterations it continues.
    with pytest.raises(CheckpointMismatch, match="learning_rate"):
        train(tiny_config(learning_rate=1e-4), SyntheticPairs(16), SyntheticPairs(8, seed=1),
              tmp_path / "b", progress=False)
    more = train(tiny_config(iterations=7), SyntheticPairs(16), SyntheticPairs(8, seed=1),
                 tmp_path / "b", progress=False)
    assert more.iteration == 7 and len(read_csv(tmp_path / "b" / "train_log.csv")) == 7


def test_nan_loss_stops_and_keeps_the_last_good_checkpoint(tmp_path):
    data = SyntheticPairs(16, nan_after=3 * 4)  # iteration 4 (index 3) sees NaN points
    with pytest.raises(TrainingDiverged, match=r"iteration 3 .*last.pt \(iteration 2\)"):
        train(tiny_config("flow"), data, SyntheticPairs(8, seed=1), tmp_path, progress=False)
    ckpt = load_checkpoint(tmp_path / "last.pt")
    assert ckpt["iteration"] == 2
    assert all(torch.isfinite(v).all() for v in ckpt["model"].values() if v.is_floating_point())


def test_bad_data_is_refused_before_training(tmp_path):
    with pytest.raises(ValueError, match="training split is empty"):
        train(tiny_config(), SyntheticPairs(0), SyntheticPairs(8), tmp_path, progress=False)
    with pytest.raises(ValueError, match="data is 32x40 but the model config expects 32x32"):
        train(tiny_config(), SyntheticPairs(8, width=40), SyntheticPairs(8), tmp_path,
              progress=False)
    assert not (tmp_path / "config.yaml").exists()


def test_bf16_step_matches_fp32():
    # The convolutions in bf16 (+ channels-last), heads in fp32: same losses and gradients.
    data = SyntheticPairs(8)
    batch = collate([data[i] for i in range(8)])
    results = []
    for precision, channels_last in (("fp32", False), ("bf16", True)):
        config = tiny_config("sepn", precision=precision, channels_last=channels_last)
        torch.manual_seed(0)
        model = build_model(config.model)
        model = model.to(memory_format=torch.channels_last) if channels_last else model
        model.eval()  # no mask noise: identical inputs
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
            out = model(batch)
        terms = compute_losses(out, batch, config)
        terms["loss"].backward()
        grad = torch.cat([p.grad.flatten() for p in model.parameters()])
        results.append((terms, grad, out["poses"].detach()))
    (t32, g32, p32), (t16, g16, p16) = results
    assert t16["loss_3d"].item() == pytest.approx(t32["loss_3d"].item(), rel=1e-3)
    assert torch.nn.functional.cosine_similarity(g32, g16, dim=0) > 0.99
    torch.testing.assert_close(p16, p32, atol=1e-3, rtol=0)


def test_shipped_configs_load():
    cpu = load_train_config(REPO / "configs" / "train_cpu.yaml")
    paper = load_train_config(REPO / "configs" / "train_paper.yaml")
    assert cpu.link_pose_weight > 0 and cpu.grounding_weight == 0
    assert cpu.consistency_trains_transition
    ablation = load_train_config(REPO / "configs" / "train_cpu_paper_losses.yaml")
    assert ablation.link_pose_weight == 0 and not ablation.consistency_trains_transition
    se3net = load_train_config(REPO / "configs" / "train_cpu_se3net.yaml")
    assert se3net.mask_label_weight > 0 and (se3net.model.height, se3net.model.width) == (60, 80)
    from sepn_drake.config import load_station_config

    noisy = load_station_config(REPO / "diagrams" / "noisy.yaml").noise
    for config in ("sepn_depth.yaml", "sepn_finetune_noisy.yaml"):
        tuned = load_train_config(REPO / "configs" / config)
        for name in ("depth_sigma_base", "depth_sigma_quadratic", "depth_sigma_offset",
                     "edge_threshold", "edge_dropout", "random_dropout",
                     "camera_position_sigma", "camera_rotation_sigma"):
            assert getattr(tuned.depth_noise, name) == getattr(noisy, name), (config, name)
        assert tuned.depth_noise_fraction > 0 and tuned.precision == "auto"
        # an override file holds only what it changes: the rest is its bases', train_cpu.yaml's
        assert tuned.consistency_weight == cpu.consistency_weight
        assert tuned.link_pose_weight == cpu.link_pose_weight
    assert load_train_config(REPO / "configs" / "sepn_depth.yaml").model.pose_head == "keypoints"
    assert load_train_config(REPO / "configs" / "sepn_finetune_noisy.yaml").init_from
    assert (cpu.model.height, cpu.model.width, cpu.model.channels) == (60, 80, "narrow")
    assert (paper.model.height, paper.model.width, paper.model.channels) == (240, 320, "wide")

    assert paper.iterations == 100000 and paper.learning_rate == 1e-4
    assert paper.batch_size == 16 and paper.consistency_weight == 10.0


def _flat(node, key=""):
    if not isinstance(node, dict) or key == "model.nominal_positions":
        return {key: node}
    return {k: v for name, value in node.items()
            for k, v in _flat(value, f"{key}.{name}" if key else str(name)).items()}


CONFIG_FOLDERS = sorted(
    [(str(p.relative_to(REPO)), "station" if p.name == "diagrams" else "train")
     for p in [REPO / "configs", REPO / "diagrams", *REPO.glob("studies/*/configs"),
               *REPO.glob("studies/*/diagrams")]])


@pytest.mark.parametrize("folder,schema_of", CONFIG_FOLDERS)
def test_override_files_hold_only_what_they_change(folder, schema_of):
    """Every config over a base (base:) holds only the values it changes from it (a value
    equal to the base's would hide what the variant is); only the roots, train_cpu.yaml
    and sim.yaml, stand alone."""
    import yaml

    from sepn_drake.config import StationConfig, load_yaml

    schema = StationConfig if schema_of == "station" else TrainConfig
    # Task sets (tasks*.yaml, push_tasks*.yaml) are lists of tasks, not overrides.
    variants = [p for p in (REPO / folder).glob("*.yaml") if "tasks" not in p.name]
    assert variants
    for path in variants:
        document = yaml.safe_load(path.read_text()) or {}
        if path.name in ("train_cpu.yaml", "sim.yaml"):
            assert "base" not in document, path
            continue
        assert "base" in document, path
        base_values = _flat(dataclasses.asdict(load_yaml(path.parent / document.pop("base"),
                                                         schema)))
        restated = {k for k, v in _flat(document).items()
                    if base_values.get(k, object()) == v}
        assert not restated, (path.name, sorted(restated))


def test_train_script_refuses_missing_data(tmp_path):
    proc = run_script("train.py", "--model", "sepn", "--data", tmp_path / "nothing", "--out",
                      tmp_path / "run")
    assert proc.returncode == 1
    assert "train.py: error:" in proc.stderr and "collect_data.py" in proc.stderr


def test_ranks_take_slices_of_one_global_batch_and_resume_with_as_many(tmp_path):
    """The fast form of the torchrun test below (marked slow): rank r of n takes the r-th
    slice of the global batch a single process would draw, and a run written by two
    processes is refused by one."""
    one = list(IterationBatches(64, 8, seed=3, start=0, stop=20))
    ranks = [list(IterationBatches(64, 4, seed=3, start=0, stop=20, rank=r, world=2))
             for r in (0, 1)]
    for it in range(20):
        assert ranks[0][it] + ranks[1][it] == one[it]
        assert not set(ranks[0][it]) & set(ranks[1][it])
    config = tiny_config("sepn", iterations=2, val_every=2)
    train(config, SyntheticPairs(16), SyntheticPairs(8, seed=1), tmp_path, progress=False)
    checkpoint = load_checkpoint(tmp_path / "last.pt", trusted=True)
    checkpoint["rng"] = checkpoint["rng"] * 2  # as two processes write it
    torch.save(checkpoint, tmp_path / "last.pt")
    with pytest.raises(CheckpointMismatch, match="written by 2 process"):
        train(dataclasses.replace(config, iterations=4), SyntheticPairs(16),
              SyntheticPairs(8, seed=1), tmp_path, progress=False)


@pytest.mark.slow
def test_ddp_two_processes_end_with_identical_weights(tmp_path):
    # The file runs as a script under torchrun: tests/ (its helper modules) on its path.
    helpers = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, "OMP_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join(filter(None, [helpers, os.environ.get("PYTHONPATH")]))}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
         __file__, str(tmp_path)], capture_output=True, text=True, timeout=240, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    w0 = torch.load(tmp_path / "rank0.pt")
    w1 = torch.load(tmp_path / "rank1.pt")
    assert w0.keys() == w1.keys()
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k
    initial = build_model(tiny_config().model).state_dict()
    assert any(not torch.equal(w0[k], initial[k]) for k in w0 if "weight" in k)  # it trained
    assert load_checkpoint(tmp_path / "run" / "last.pt")["iteration"] == 4
    assert len(load_checkpoint(tmp_path / "run" / "last.pt")["rng"]) == 2


def _ddp_worker(out_dir: str) -> None:
    """Run by the DDP test under torchrun: trains 4 iterations and saves this rank's weights."""
    config = tiny_config("sepn", iterations=4)
    result = train(config, SyntheticPairs(32), SyntheticPairs(8, seed=1),
                   Path(out_dir) / "run", progress=False)
    torch.save(result.model.state_dict(), Path(out_dir) / f"rank{os.environ['RANK']}.pt")


if __name__ == "__main__":
    _ddp_worker(sys.argv[1])
