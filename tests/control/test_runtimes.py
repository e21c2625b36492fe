"""The pose path on every installed inference runtime matches eager fp32 PyTorch.

The tests marked ``fast_extra`` need the optional runtimes (``pip install -e ".[fast]"``):
without them they skip, saying so, and ``test_a_missing_runtime_package_is_named`` checks
the error a user gets instead."""

import pytest
import torch

from sepn_drake.control import runtimes
from sepn_drake.control.runtimes import RUNTIMES, available, missing_packages, pose_encoder
from sepn_drake.learning.models import ModelConfig, build_model
from sepn_drake.learning.precision import cpu_info

OPTIONAL = ("onnxruntime", "openvino", "openvino_int8")


def _require(runtime):
    """Skips the test where ``runtime``'s packages are missing, naming them and the extra."""
    missing = missing_packages(runtime)
    if missing:
        pytest.skip(f"{runtime} needs {', '.join(missing)}, not installed: "
                    'pip install -e ".[fast]"')


def _fast(runtime):
    """A parameter for ``runtime``, marked fast_extra where it needs the [fast] extra."""
    return pytest.param(runtime, marks=pytest.mark.fast_extra) if runtime in OPTIONAL \
        else runtime


def _net(kind, pose_head, size=(32, 48)):
    torch.manual_seed(0)
    net = build_model(ModelConfig(kind=kind, height=size[0], width=size[1],
                                  pose_head=pose_head, keypoints=4)).eval()
    with torch.no_grad():  # poses well away from the identity, so errors show
        net.pose_head[-1].weight.mul_(300)
    return net


def _inputs(net, seed=1):
    g = torch.Generator().manual_seed(seed)
    c = net.config
    points = torch.randn(1, 3, c.height, c.width, generator=g) * 0.3
    points[:, 2] += 1.5
    q = torch.randn(1, 7, generator=g) if c.joint_angles else None
    return points, q


@pytest.mark.parametrize("runtime", [_fast(r) for r in ("eager", "onnxruntime", "openvino")])
@pytest.mark.parametrize("kind,pose_head", [("sepn", "fc"), ("sepn_ja", "keypoints")])
def test_runtime_matches_eager_fp32(runtime, kind, pose_head):
    _require(runtime)
    net = _net(kind, pose_head)
    points, q = _inputs(net)  # not the export's example input
    with torch.no_grad():
        reference = net.poses(points, q)
    assert reference[..., 3].abs().max() > 1e-2  # far from the identity
    poses = pose_encoder(net, runtime, "fp32")(points, q)
    assert poses.shape == reference.shape and poses.dtype == torch.float32
    torch.testing.assert_close(poses, reference, atol=1e-4, rtol=0)


@pytest.mark.slow
def test_compiled_pose_path_matches_eager_fp32():
    _check_compiled_pose_path()


def test_compiled_pose_path_smoke(monkeypatch):
    """The fast form: the same "compile" path, its graph run by dynamo's aot_eager backend
    rather than built into C++ by inductor."""
    monkeypatch.setattr(runtimes, "COMPILE_BACKEND", "aot_eager")
    torch._dynamo.reset()
    _check_compiled_pose_path()


def _check_compiled_pose_path():
    net = _net("sepn", "fc")
    points, q = _inputs(net)
    with torch.no_grad():
        reference = net.poses(points, q)
    torch.testing.assert_close(pose_encoder(net, "compile", "fp32")(points, q), reference,
                               atol=1e-4, rtol=0)


def test_unknown_runtime_and_precision_are_named():
    net = _net("sepn", "fc")
    with pytest.raises(ValueError, match="tensorrt"):
        pose_encoder(net, "tensorrt")
    with pytest.raises(ValueError, match="fp16"):
        pose_encoder(net, "eager", "fp16")
    assert "eager" in available() and set(available()) <= set(RUNTIMES)


@pytest.mark.fast_extra
@pytest.mark.parametrize("runtime", ["onnxruntime", "openvino"])
def test_servo_model_on_a_runtime_gives_eager_residuals(runtime):
    import copy

    import numpy as np

    from sepn_drake.control.servo_models import LearnedPoses, LearnedTransition

    _require(runtime)
    net = _net("sepn_ja", "fc")
    points, q = _inputs(net, seed=2)
    paths = [LearnedPoses(copy.deepcopy(net), "fp32", runtime=r) for r in ("eager", runtime)]
    poses = [path(points[0].numpy(), q[0].numpy()) for path in paths]
    goal = poses[0] + 0.01
    transition = LearnedTransition(net)
    U = np.vstack([np.zeros(7), 1e-3 * np.eye(7)])
    eager, other = (transition.residuals(p, goal, list(range(7)))(U) for p in poses)
    np.testing.assert_allclose(other, eager, atol=1e-4, rtol=0)


def _calibration(net, frames=8):
    return torch.cat([_inputs(net, seed=s)[0] for s in range(10, 10 + frames)]).numpy()


@pytest.mark.fast_extra
@pytest.mark.parametrize("kind,pose_head", [("sepn", "fc"), ("sepn_ja", "keypoints")])
def test_int8_runtime_runs_int8_convolutions_close_to_eager_fp32(kind, pose_head):
    _require("openvino_int8")
    net = _net(kind, pose_head)
    points, q = _inputs(net)  # not among the calibration clouds
    with torch.no_grad():
        reference = net.poses(points, q)
    encode = pose_encoder(net, "openvino_int8", "fp32", calibration=_calibration(net))
    poses = encode(points, q)
    assert poses.shape == reference.shape and poses.dtype == torch.float32
    # Quantised (fp32 runtimes agree to ~1e-6), and close: ~1e-3 measured on these small
    # untrained nets with VNNI, 1.5e-2 with oneDNN kept off it (ONEDNN_MAX_CPU_ISA=
    # AVX512_CORE: 16-bit intermediate sums); the trained 60x80 checkpoint's poses move
    # by ~4e-2 (docs/benchmarks.md).
    error = float((poses - reference).abs().max())
    assert 1e-5 < error < 3e-2, error
    convolutions = [op.get_rt_info()["runtimePrecision"].astype(str)
                    for op in encode.compiled_model.get_runtime_model().get_ops()
                    if op.get_rt_info()["layerType"].astype(str) == "Convolution"]
    # OpenVINO picks the 8-bit kernels by CPU: i8 throughout on the Xeon with AMX; u8
    # activations, and a layer or two kept in f32, on an AMD EPYC with AVX2 only and on one
    # with AVX-512 VNNI (family 26: {u8}, and {u8, f32} for the keypoint head). Most
    # convolutions run in 8 bits on every CPU kind seen; none fell back wholesale to f32.
    eight_bit = sum(c in ("i8", "u8") for c in convolutions)
    assert eight_bit > len(convolutions) / 2, convolutions
    if "amx_int8" in cpu_info()[1]:
        assert set(convolutions) == {"i8"}


def test_int8_runtime_says_what_calibration_to_pass():
    """The arguments are checked before the packages: these errors come with or without
    the [fast] extra."""
    net = _net("sepn", "fc")
    with pytest.raises(ValueError, match=r"calibration=.*\(N, 3, 32, 48\).*calibration_points"):
        pose_encoder(net, "openvino_int8", "fp32")
    with pytest.raises(ValueError, match=r"\(N >= 1, 3, 32, 48\), got shape \(2, 3, 60, 80\)"):
        pose_encoder(net, "openvino_int8", "fp32", calibration=torch.zeros(2, 3, 60, 80))
    with pytest.raises(ValueError, match="precision 'fp32'"):
        pose_encoder(net, "openvino_int8", "bf16", calibration=_calibration(net, 1))
    with pytest.raises(ValueError, match="calibration is for runtime 'openvino_int8'"):
        pose_encoder(net, "eager", calibration=_calibration(net, 1))


@pytest.mark.parametrize("runtime", OPTIONAL)
def test_a_missing_runtime_package_is_named(runtime, monkeypatch):
    """Where a runtime's packages are missing, pose_encoder's ImportError names them and the
    extra that installs them; here with every optional package hidden (so it runs with or
    without them), and with the packages this machine really lacks."""
    net = _net("sepn", "fc")
    calibration = _calibration(net, 1) if runtime == "openvino_int8" else None
    really_missing = missing_packages(runtime)
    if really_missing:
        with pytest.raises(ImportError) as error:
            pose_encoder(net, runtime, "fp32", calibration=calibration)
        message = str(error.value)
        assert all(m in message for m in really_missing), message
        assert 'pip install -e ".[fast]"' in message
    monkeypatch.setattr(runtimes, "_installed", lambda module: False)
    assert available() == ("eager", "compile")
    needed = runtimes._MODULES[runtime]
    assert missing_packages(runtime) == needed
    with pytest.raises(ImportError, match=rf"runtime '{runtime}' needs the package\(s\) "
                       rf"{', '.join(needed)}, not installed here: "
                       r'pip install -e "\.\[fast\]"'):
        pose_encoder(net, runtime, "fp32", calibration=calibration)


def test_servo_config_asks_int8_for_calibration_data():
    from sepn_drake.control.servo_config import RuntimeConfig, ServoConfig

    with pytest.raises(ValueError, match="calibration_data=data/sim"):
        ServoConfig(runtime=RuntimeConfig(name="openvino_int8")).validate()
    ServoConfig(runtime=RuntimeConfig(name="openvino_int8",
                                      calibration_data="data/sim")).validate()
    ServoConfig().validate()  # the default (eager) needs no data
