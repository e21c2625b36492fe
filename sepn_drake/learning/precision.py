"""The precision policy: what the networks' convolutions run in, for training and the servo.

Precision is "fp32", "bf16" (the convolutions under bf16 autocast with channels-last
memory; the vector heads, the SE(3) maths and the transform layer always stay fp32:
``full_precision``) or "auto", which this module turns into one of the other two (the
servo's measured choice: ``control/precision_choice.py``, by this module's rules):

- training on a CPU with bf16 matrix units (AMX or AVX512-BF16): "auto" is bf16,
  elsewhere fp32 (emulated bf16 is several times slower than fp32);
- training on CUDA: "auto" is fp32;
- the servo: "auto" is the precision measured faster on this CPU for each net and input
  size, fp32 without timing where the CPU has no bf16 units or the net's control acts
  through its (bf16) convolutions (``control_path_fp32`` false, the flow nets: the servo's
  1e-3 finite difference of their flow would drown in bf16 rounding). That choice needs
  the servo's runtimes: ``sepn_drake.control.precision_choice``.
"""

import contextlib
import functools
import platform

import torch

PRECISIONS = ("auto", "fp32", "bf16")


@functools.cache
def cpu_info() -> tuple[str, frozenset]:
    """(model name, feature flags) of this machine's CPU from /proc/cpuinfo (empty flags
    where it cannot be read)."""
    model, flags = platform.processor(), frozenset()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                if line.startswith("flags"):
                    flags = frozenset(line.split(":", 1)[1].split())
                    break
    except OSError:
        pass
    return model, flags


def bf16_is_fast() -> bool:
    """Whether this CPU has bf16 matrix units (AMX or AVX512-BF16), where bf16 autocast +
    channels-last runs the convolutions several times faster; elsewhere it is slower."""
    flags = cpu_info()[1]
    return "amx_bf16" in flags or "avx512_bf16" in flags


def check_precision(precision: str, what: str = "precision") -> None:
    """ValueError unless ``precision`` is one of PRECISIONS."""
    if precision not in PRECISIONS:
        raise ValueError(f"{what} {precision!r} is not 'auto', 'fp32' or 'bf16'")


def resolve_precision(precision: str) -> str:
    """"auto" -> "bf16" where this CPU has bf16 matrix units, else "fp32"; "fp32" and
    "bf16" pass through: training's choice from the CPU (the servo's is measured:
    ``control.precision_choice``)."""
    check_precision(precision)
    if precision == "auto":
        return "bf16" if bf16_is_fast() else "fp32"
    return precision


def training_precision(precision: str, device_type: str) -> str:
    """The precision a training run on ``device_type`` ("cpu", "cuda") uses: "auto" is
    fp32 on CUDA and the CPU's choice (``resolve_precision``) on a CPU."""
    if precision == "auto" and device_type == "cuda":
        return "fp32"
    return resolve_precision(precision)


def autocast(device_type: str, precision: str):
    """The autocast context of a resolved ``precision`` ("fp32": autocast off)."""
    return torch.autocast(device_type, dtype=torch.bfloat16, enabled=precision == "bf16")


def full_precision(x: torch.Tensor):
    """A context that switches autocast off, for the vector heads and the SE(3) maths (a
    no-op context where autocast is off already: entering torch.autocast costs more than
    a small layer, and the fp32 servo enters it several times a step)."""
    if not torch.is_autocast_enabled(x.device.type):
        return contextlib.nullcontext()
    return torch.autocast(x.device.type, enabled=False)
