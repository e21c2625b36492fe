"""The servo's precision "auto" (control/precision_choice.py): the rules that need no
timing, the faster of the measured candidates, and the cache. A fake timing function
stands in for the measurement: nothing here asserts on a measured time."""

import json

import pytest

from sepn_drake.config import CACHE_ENV
from sepn_drake.control import precision_choice
from sepn_drake.control.precision_choice import CACHE_FILE, TIMING_ENV, choose
from sepn_drake.control.servo_models import LearnedPoses, PointSpaceModel
from sepn_drake.learning import precision as policy
from sepn_drake.learning.models import ModelConfig, build_model


class FakeTimer:
    """``time_candidates`` with set answers, counting its calls."""

    def __init__(self, **ms):
        self.ms, self.calls = ms, 0

    def __call__(self, candidates):
        self.calls += 1
        assert tuple(candidates) == ("fp32", "bf16")
        return dict(self.ms)


@pytest.fixture
def timing_on(monkeypatch, tmp_path):
    monkeypatch.setenv(TIMING_ENV, "1")
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "cache"))
    return tmp_path / "cache" / CACHE_FILE


def test_rules_decide_without_timing(timing_on, monkeypatch):
    timer = FakeTimer(fp32=2.0, bf16=1.0)
    fixed = choose("bf16", True, "k", timer, bf16_supported=False)
    assert (fixed.used, fixed.how) == ("bf16", "set")  # asked for: used as asked
    flow = choose("auto", False, "k", timer, bf16_supported=True)
    assert (flow.used, flow.how) == ("fp32", "rule") and "finite difference" in flow.why
    plain = choose("auto", True, "k", timer, bf16_supported=False)
    assert (plain.used, plain.how) == ("fp32", "rule") and "no bf16 units" in plain.why
    int8 = choose("auto", True, "k", timer, bf16_supported=True, runtime="openvino_int8")
    assert (int8.used, int8.how) == ("fp32", "rule") and "fp32 only" in int8.why
    monkeypatch.setattr(policy, "bf16_is_fast", lambda: False)  # the default: this CPU's flags
    assert choose("auto", True, "k", timer).how == "rule"
    monkeypatch.setenv(TIMING_ENV, "0")
    off = choose("auto", True, "k", timer, bf16_supported=True)
    assert (off.used, off.how) == ("fp32", "rule") and TIMING_ENV in off.why
    assert timer.calls == 0 and not timing_on.exists()
    with pytest.raises(ValueError, match="fp16"):
        choose("fp16", True, "k", timer)


@pytest.mark.parametrize("ms,faster", [({"fp32": 1.0, "bf16": 1.6}, "fp32"),
                                       ({"fp32": 3.0, "bf16": 1.0}, "bf16"),
                                       ({"fp32": 1.0, "bf16": 1.0}, "fp32")])
def test_auto_keeps_the_faster_and_caches_it(timing_on, ms, faster):
    timer = FakeTimer(**ms)
    first = choose("auto", True, "cpu|net", timer, bf16_supported=True)
    assert (first.used, first.how, first.cached, first.ms) == (faster, "measured", False, ms)
    assert "measured at load" in first.why and f"{faster} is faster" in first.why
    again = choose("auto", True, "cpu|net", timer, bf16_supported=True)
    assert timer.calls == 1  # the second load reads the cache
    assert (again.used, again.how, again.cached, again.ms) == (faster, "measured", True, ms)
    other = choose("auto", True, "cpu|other net", FakeTimer(fp32=9.0, bf16=1.0),
                   bf16_supported=True)
    assert other.used == "bf16"  # a key of its own
    document = json.loads(timing_on.read_text())
    assert set(document["choices"]) == {"cpu|net", "cpu|other net"}
    assert document["choices"]["cpu|net"] == {"used": faster, "ms": ms}


@pytest.mark.parametrize("text", ["{not json", "[]", '{"format": 1, "choices": {"k": 3}}',
                                  '{"format": 0, "choices": {}}'])
def test_a_corrupt_cache_is_ignored_and_rewritten(timing_on, text):
    timing_on.parent.mkdir(parents=True)
    timing_on.write_text(text)
    timer = FakeTimer(fp32=2.0, bf16=1.0)
    assert choose("auto", True, "k", timer, bf16_supported=True).used == "bf16"
    assert timer.calls == 1
    assert precision_choice.read_cache(timing_on) == {"k": {"used": "bf16",
                                                          "ms": {"fp32": 2.0, "bf16": 1.0}}}


def test_an_unwritable_cache_leaves_the_choice_measured(monkeypatch, tmp_path):
    monkeypatch.setenv(TIMING_ENV, "1")
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv(CACHE_ENV, str(blocker / "below"))  # not a folder
    choice = choose("auto", True, "k", FakeTimer(fp32=1.0, bf16=2.0), bf16_supported=True)
    assert (choice.used, choice.how) == ("fp32", "measured")


def test_the_key_names_cpu_torch_net_size_runtime_and_threads():
    import torch

    net = build_model(ModelConfig(kind="sepn_ja", height=32, width=48))
    key = precision_choice.cache_key(net, "eager", 1)
    for part in (policy.cpu_info()[0], torch.__version__, "sepn_ja", "narrow", "32x48",
                 "eager", "1 threads", "poses"):
        assert part in key
    assert key != precision_choice.cache_key(net, "eager", 2)
    assert key != precision_choice.cache_key(net, "openvino", 1)


def test_servo_models_say_their_choice(timing_on, monkeypatch):
    """LearnedPoses and PointSpaceModel carry the choice their record shows; on a bf16 CPU
    (faked) "auto" runs the faster candidate of the (faked) timing."""
    net = build_model(ModelConfig(kind="sepn", height=32, width=32))
    assert LearnedPoses(net, "fp32").choice.record() == {
        "requested": "fp32", "used": "fp32", "how": "set", "why": "precision fp32 asked for"}
    monkeypatch.setattr(policy, "bf16_is_fast", lambda: False)
    plain = LearnedPoses(net, "auto").choice
    assert (plain.used, plain.how) == ("fp32", "rule")
    monkeypatch.setattr(policy, "bf16_is_fast", lambda: True)
    monkeypatch.setattr(precision_choice, "pose_path_timer",
                        lambda net, runtime, threads: FakeTimer(fp32=5.0, bf16=1.0))
    poses = LearnedPoses(net, "auto", threads=1)
    assert (poses.choice.used, poses.precision.name) == ("bf16", "bf16")
    record = poses.choice.record()
    assert record["how"] == "measured" and record["ms"] == {"fp32": 5.0, "bf16": 1.0}
    flow = PointSpaceModel(build_model(ModelConfig(kind="flow", height=32, width=32)))
    assert (flow.choice.used, flow.choice.how) == ("fp32", "rule")


def test_the_real_timers_return_a_time_per_candidate():
    """The timers run (their numbers are not checked: a shared CPU's times are noise)."""
    net = build_model(ModelConfig(kind="sepn", height=32, width=32))
    ms = precision_choice.pose_path_timer(net, "eager", 1)(("fp32",))
    assert set(ms) == {"fp32"} and ms["fp32"] > 0
    se3net = build_model(ModelConfig(kind="se3net", height=32, width=32))
    assert set(precision_choice.flow_timer(se3net, 1)(("fp32",))) == {"fp32"}


def test_the_rate_rule_sweeps_both_precisions_by_name():
    """studies/wrist/rate.py's eight sweeps name fp32 and bf16: none leaves it to "auto"."""
    import importlib.util

    from sepn_drake.config import REPO_ROOT

    spec = importlib.util.spec_from_file_location("wrist_rate", REPO_ROOT / "studies" /
                                                  "wrist" / "rate.py")
    rate = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rate)
    precisions = [v["runtime.precision"] for v in rate.VARIANTS.values()]
    assert sorted(set(precisions)) == ["bf16", "fp32"] and len(precisions) == 8
    assert precisions.count("fp32") == precisions.count("bf16") == 4
