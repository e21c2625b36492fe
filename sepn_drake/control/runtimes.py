"""Inference runtimes for the SE3-Pose-Net pose path (encoder + pose head): the servo's
per-frame network call.

``pose_encoder(net, runtime, precision)`` returns ``f(points, joint_angles=None)`` ->
(B, K, 3, 4) float32 poses, the same as ``net.poses`` under the servo's precision:

- ``"eager"``: plain PyTorch (the fallback; always available). In fp32 the encoder runs
  as ``FoldedEncoder`` (BatchNorm folded into the convolutions, functional calls): the
  same poses to ~1e-6, without the per-module overhead that dominated the 60x80 step.
- ``"compile"``: ``torch.compile`` (inductor; needs a C compiler at the first call).
- ``"onnxruntime"``: exported to ONNX, run by ONNX Runtime (fp32 only).
- ``"openvino"``: converted by OpenVINO from the PyTorch module (fp32, or bf16 where
  the CPU has bf16 units).
- ``"openvino_int8"``: static int8. The ONNX export is quantised by ONNX Runtime's tool
  (QDQ: every convolution's weights per output channel and its input activations,
  symmetric int8, ranges from min/max over ``calibration`` point clouds; the fully
  connected layers and SE(3) maths stay fp32) and run by OpenVINO, which executes the
  quantised convolutions in int8 (AMX / VNNI). It needs calibration data: a few real
  depth point clouds at the net's resolution (``calibration_points`` reads them from
  recorded shards). Not accurate enough for the 1e-3 pose rule (``docs/benchmarks.md``).

The last three are optional packages (the ``[fast]`` extra: ``pip install -e ".[fast]"``);
``available()`` says which runtimes this environment has, and ``pose_encoder`` raises an
ImportError naming the missing packages and the extra. Both pose heads ("fc", "keypoints") export.
Every runtime is built for one input shape (batch 1 by default, the servo's), on the
net's weights at build time: rebuild it after changing them.

Precision "bf16" means what it means for the servo (``Precision``):
the convolutions in bf16 (autocast + channels-last in torch; OpenVINO's bf16 inference
hint), the vector heads and SE(3) maths in fp32 where the runtime keeps them so.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import tempfile

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from threadpoolctl import threadpool_limits

from ..learning.precision import autocast
from ..sim import se3

RUNTIMES = ("eager", "compile", "onnxruntime", "openvino", "openvino_int8")
# What "compile" hands dynamo's graph to; the suite's fast form swaps in "aot_eager",
# which captures the same graph without inductor's C++ build (20-60 s on a fresh machine).
COMPILE_BACKEND = "inductor"
_MODULES = {"onnxruntime": ("onnxruntime", "onnx"), "openvino": ("openvino",),
            "openvino_int8": ("onnxruntime", "onnx", "openvino")}
# What installs the optional runtimes' packages (pyproject.toml's [fast] extra).
FAST_EXTRA = 'pip install -e ".[fast]"'


def _installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def missing_packages(runtime: str) -> tuple[str, ...]:
    """The packages ``runtime`` needs that are not installed here (none for eager and
    compile)."""
    return tuple(m for m in _MODULES.get(runtime, ()) if not _installed(m))


def available() -> tuple[str, ...]:
    """The runtimes whose packages are installed here."""
    return tuple(r for r in RUNTIMES if not missing_packages(r))


class PosePath(nn.Module):
    """``net.poses`` as a module of its own (what the runtimes export): points (B, 3, H, W)
    [, joint angles (B, n)] -> poses (B, K, 3, 4)."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, points, joint_angles=None):
        return self.net.poses(points, joint_angles)


def _example(net, batch: int):
    c = net.config
    g = torch.Generator().manual_seed(0)
    points = torch.randn(batch, 3, c.height, c.width, generator=g) * 0.3
    points[:, 2] += 1.5
    q = torch.randn(batch, c.num_joints, generator=g) if c.joint_angles else None
    return points, q


def _threads(threads: int | None) -> int:
    return int(threads or torch.get_num_threads())


def pose_encoder(net, runtime: str = "eager", precision: str = "fp32", batch: int = 1,
                 threads: int | None = None, calibration=None):
    """The pose path of the SE3-Pose-Net ``net`` (eval mode) on ``runtime`` (see the module
    docstring), in ``precision`` "fp32" or "bf16"; ``threads`` for the runtimes with their
    own thread pools (default: torch's). ``calibration``: for "openvino_int8" only (and
    required there), real point clouds (N, 3, H, W) at the net's resolution that set the
    int8 ranges. Returns f(points, joint_angles=None) -> poses."""
    if runtime not in RUNTIMES:
        raise ValueError(f"runtime {runtime!r} is not one of {RUNTIMES}")
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"precision {precision!r} is not 'fp32' or 'bf16'")
    # The arguments are checked before the packages: a bad call says so on any machine.
    bf16 = precision == "bf16"
    if runtime == "onnxruntime" and bf16:
        raise ValueError("ONNX Runtime runs the pose path in fp32 only")
    if runtime == "openvino_int8":
        if bf16:
            raise ValueError("openvino_int8 runs the layers it does not quantise in fp32: "
                             "pass precision 'fp32' (in a servo: runtime.precision=fp32)")
        calibration = _check_calibration(net, calibration)
    elif calibration is not None:
        raise ValueError(f"calibration is for runtime 'openvino_int8', not {runtime!r}")
    missing = missing_packages(runtime)
    if missing:
        raise ImportError(f"runtime {runtime!r} needs the package(s) {', '.join(missing)}, "
                          f"not installed here: {FAST_EXTRA} (the optional [fast] extra)")
    net = net.eval()
    if runtime in ("eager", "compile"):
        return _torch_encoder(net, bf16, runtime == "compile")
    example = _example(net, batch)
    if runtime == "onnxruntime":
        return _onnxruntime_encoder(net, example, _threads(threads))
    if runtime == "openvino_int8":
        return _int8_encoder(net, example, calibration, _threads(threads))
    return _openvino_encoder(net, example, bf16, _threads(threads))


def calibration_points(data_dir, frames: int = 32, split: str = "val") -> np.ndarray:
    """``frames`` point clouds (N, 3, H, W) float32, evenly spaced over the ``split`` of the
    recorded shards in ``data_dir`` (``scripts/collect_data.py``): calibration data for
    "openvino_int8"."""
    from ..data.dataset import FramePairDataset

    data = FramePairDataset(data_dir, split=split)
    picks = np.linspace(0, len(data) - 1, min(frames, len(data))).astype(int)
    return np.stack([data[int(i)]["points"].numpy() for i in picks]).astype(np.float32)


def _check_calibration(net, calibration) -> np.ndarray:
    c = net.config
    if calibration is None:
        raise ValueError(
            "runtime 'openvino_int8' needs calibration data to set its int8 ranges: pass "
            f"calibration=<real depth point clouds, an array (N, 3, {c.height}, {c.width})>, "
            "e.g. sepn_drake.control.runtimes.calibration_points('data/sim') from recorded shards; "
            "in a servo config, runtime.calibration_data: <directory of recorded shards> "
            "(--servo runtime.name=openvino_int8 runtime.precision=fp32 "
            "runtime.calibration_data=data/sim)")
    calibration = np.asarray(calibration, np.float32)
    if calibration.ndim != 4 or calibration.shape[1:] != (3, c.height, c.width) \
            or not len(calibration):
        raise ValueError(f"calibration must be point clouds (N >= 1, 3, {c.height}, "
                         f"{c.width}), got shape {calibration.shape}")
    if not np.isfinite(calibration).all():
        raise ValueError("calibration point clouds hold NaN or infinity")
    return calibration


class Precision:
    """The precision a servo's learned model runs its convolutions in: "fp32" or "bf16"
    (autocast + channels-last; the vector heads and SE(3) stay fp32, as in training).
    A servo's "auto" is decided before, per net (``precision_choice.choose``)."""

    def __init__(self, net, precision: str):
        if precision not in ("fp32", "bf16"):
            raise ValueError(f"Precision takes 'fp32' or 'bf16', not {precision!r} (a servo's "
                             "'auto' is decided by sepn_drake.control.precision_choice.choose)")
        self.name = precision
        self.bf16 = precision == "bf16"
        if self.bf16:
            net.to(memory_format=torch.channels_last)

    def __call__(self):
        return autocast("cpu", self.name)

    def layout(self, points: torch.Tensor) -> torch.Tensor:
        return points.contiguous(memory_format=torch.channels_last) if self.bf16 else points


class FoldedEncoder:
    """An eval-mode net's encoder for fp32 inference, on its weights at build time: each
    block Conv -> MaxPool -> BatchNorm -> PReLU as three functional calls. Where every
    BatchNorm scale of a block is positive it commutes with the max-pool, so scale and
    shift go into the convolution's weights and bias; otherwise it stays one affine op
    after the pool. It runs channels-last: torch's channels-first max-pool is scalar code,
    5-6x slower there (the 60x80 net's pools cost half as much as its convolutions).
    Returns every block's output, as ``Encoder`` does."""

    def __init__(self, encoder: nn.Module):
        self.blocks = []
        with torch.no_grad():
            for conv, pool, bn, prelu in encoder.blocks:
                scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
                shift = bn.bias - bn.running_mean * scale
                if pool.kernel_size != 2 or pool.stride != 2 or conv.bias is not None:
                    raise ValueError("FoldedEncoder expects Encoder's blocks (bias-free "
                                     "convolution, 2x2 max-pool)")
                if bool((scale > 0).all()):  # max(a x + b) = a max(x) + b for a > 0
                    fold = (conv.weight * scale[:, None, None, None], shift, None)
                else:
                    fold = (conv.weight, None, (scale[:, None, None], shift[:, None, None]))
                weight, bias, affine = fold
                self.blocks.append((weight.contiguous(memory_format=torch.channels_last),
                                    bias, conv.padding, affine,
                                    prelu.weight.detach().clone()))

    def __call__(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = x.contiguous(memory_format=torch.channels_last)
        features = []
        for weight, bias, padding, affine, slope in self.blocks:
            x = F.max_pool2d(F.conv2d(x, weight, bias, 1, padding), 2)
            if affine is not None:
                x = torch.addcmul(affine[1], x, affine[0])
            x = F.prelu(x, slope)
            features.append(x)
        return features


def _torch_encoder(net, bf16: bool, compiled: bool):
    precision = Precision(net, "bf16" if bf16 else "fp32")
    folded = None if bf16 or compiled else FoldedEncoder(net.encoder)

    def run(points, joint_angles=None):
        if folded is not None:  # the head's small SE(3) maths in numpy (a dozen ops)
            net.check_input(points)
            vectors = net.pose_vectors(folded(points), points, joint_angles)
            return torch.from_numpy(se3.pose_to_matrix(vectors.numpy()))
        with precision():
            return net.poses(precision.layout(points), joint_angles).float()

    if compiled:
        run = torch.compile(run, dynamic=False, backend=COMPILE_BACKEND)

    @torch.no_grad()
    def encode(points, joint_angles=None):
        return run(points, joint_angles)

    return encode


def _inputs(example):
    points, q = example
    names = ["points"] + (["joint_angles"] if q is not None else [])
    args = (points,) if q is None else (points, q)
    return names, args


def _export_onnx(net, args, names, path: str) -> None:
    with torch.no_grad():
        torch.onnx.export(PosePath(net).eval(), args, path, input_names=names,
                          output_names=["poses"], dynamo=True, optimize=True,
                          external_data=False, verbose=False)


def _onnxruntime_encoder(net, example, threads: int):
    import onnxruntime as ort

    names, args = _inputs(example)
    with tempfile.TemporaryDirectory(prefix="sepn_onnx_") as tmp:
        path = os.path.join(tmp, "pose_path.onnx")
        _export_onnx(net, args, names, path)
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        session = ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])
    run = session.run

    def encode(points, joint_angles=None):
        feed = {"points": np.ascontiguousarray(points.detach().numpy(), np.float32)}
        if joint_angles is not None:
            feed["joint_angles"] = np.asarray(joint_angles, np.float32)
        return torch.from_numpy(run(None, feed)[0])

    return encode


def _quantise_onnx(path: str, out: str, names, calibration: np.ndarray, batch: int,
                   num_joints: int) -> None:
    """ONNX Runtime's static QDQ quantisation of the convolutions of the model at ``path``,
    calibrated on ``calibration`` (fed ``batch`` frames at a time, wrapping around). The
    joint angles reach no quantised layer (only the fp32 pose head), so they are fed as
    zeros. Symmetric int8 activations and weights: the form OpenVINO runs in int8 (it ran
    asymmetric int8 activations 12x slower at 240x320, 76 against 6 ms)."""
    from onnxruntime.quantization import (
        CalibrationDataReader,
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    class Frames(CalibrationDataReader):
        def __init__(self):
            starts = range(0, len(calibration), batch)
            self._feeds = iter([self._feed(s) for s in starts])

        @staticmethod
        def _feed(start):
            index = np.arange(start, start + batch) % len(calibration)
            feed = {"points": calibration[index]}
            if "joint_angles" in names:
                feed["joint_angles"] = np.zeros((batch, num_joints), np.float32)
            return feed

        def get_next(self):
            return next(self._feeds, None)

    previous = logging.root.manager.disable
    logging.disable(logging.WARNING)  # its advice to pre-process (whose shape pass fails here)
    try:
        quantize_static(path, out, Frames(), quant_format=QuantFormat.QDQ,
                        op_types_to_quantize=["Conv"], per_channel=True,
                        activation_type=QuantType.QInt8, weight_type=QuantType.QInt8,
                        calibrate_method=CalibrationMethod.MinMax,
                        extra_options={"ActivationSymmetric": True, "WeightSymmetric": True})
    finally:
        logging.disable(previous)


def _int8_encoder(net, example, calibration: np.ndarray, threads: int):
    import openvino as ov

    names, args = _inputs(example)
    with tempfile.TemporaryDirectory(prefix="sepn_int8_") as tmp:
        path, quantised = os.path.join(tmp, "pose_path.onnx"), os.path.join(tmp, "int8.onnx")
        _export_onnx(net, args, names, path)
        _quantise_onnx(path, quantised, names, calibration, len(args[0]),
                       net.config.num_joints)
        model = ov.Core().read_model(quantised)
        return _openvino_run(model, False, threads)


def _openvino_encoder(net, example, bf16: bool, threads: int):
    import openvino as ov

    names, args = _inputs(example)
    with torch.no_grad():
        model = ov.convert_model(PosePath(net), example_input=args,
                                 input=[(n, list(a.shape)) for n, a in zip(names, args)])
    return _openvino_run(model, bf16, threads)


def _openvino_run(model, bf16: bool, threads: int):
    """f(points, joint_angles=None) -> poses for the OpenVINO ``model`` (inputs in the order
    points, joint angles), compiled for the CPU at batch latency on ``threads``."""
    import openvino as ov

    config = {"INFERENCE_PRECISION_HINT": "bf16" if bf16 else "f32",
              "INFERENCE_NUM_THREADS": threads, "PERFORMANCE_HINT": "LATENCY",
              "NUM_STREAMS": 1}
    compiled = ov.Core().compile_model(model, "CPU", config)
    request = compiled.create_infer_request()

    def encode(points, joint_angles=None):
        # Tensors that share the arrays' memory, then a plain infer(): no data dispatcher.
        arrays = [np.ascontiguousarray(points.detach().numpy(), np.float32)]
        if joint_angles is not None:
            arrays.append(np.ascontiguousarray(np.asarray(joint_angles), np.float32))
        for i, a in enumerate(arrays):
            request.set_input_tensor(i, ov.Tensor(a, shared_memory=True))
        request.infer()
        return torch.from_numpy(request.get_output_tensor(0).data.copy())

    encode.compiled_model = compiled  # what OpenVINO runs (its layers' precisions)
    return encode


@contextlib.contextmanager
def compute_threads(n: int):
    """Torch and NumPy's BLAS run on ``n`` threads inside, as before outside: a
    convolution's sums are ordered by its thread count, and a servo near its tolerance can
    tip either way; the NumPy transition's matmuls (the planner's rollouts) on a BLAS pool
    of every core ran 4-5x slower than on one thread on a loaded machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        with threadpool_limits(limits=n, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(before)
