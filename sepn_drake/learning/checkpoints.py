"""Checkpoint files: writing, reading, exporting and checking them, and rebuilding the model
one describes.

A checkpoint (written by ``training.train`` or ``export_checkpoint``) describes itself: the
model config, resolution, camera intrinsics, training config and data description beside the
weights, so ``load_model`` rebuilds the model without flags. Inference reads it with
``torch.load(weights_only=True)`` (tensors and plain values only, so a shared file cannot run
code); files are written atomically, so a crash or a full disk keeps the previous one.

The servo (``sepn_drake.control``) and evaluation read models through this module, without
importing the trainer.
"""

import _compat_pickle
import dataclasses
import io
import math
import pickle
import zipfile
from pathlib import Path

import numpy as np
import torch
from torch.torch_version import TorchVersion

from ..files import write_atomically, write_failure
from .models import ModelConfig, build_model

CHECKPOINT_FORMAT = "sepn_drake checkpoint 1"


class CheckpointError(ValueError):
    """A checkpoint file cannot be used (missing, truncated, corrupt, not a sepn_drake
    checkpoint, holding more than weights and plain metadata) or cannot be written; the
    message names the file and what to do."""


class CheckpointMismatch(CheckpointError):
    """A readable checkpoint belongs to another model, camera or run."""


def intrinsics_dict(intrinsics) -> dict:
    """Camera intrinsics (a dataclass or a mapping) as the plain dict a checkpoint holds."""
    if dataclasses.is_dataclass(intrinsics):
        intrinsics = dataclasses.asdict(intrinsics)
    return {k: v if isinstance(v, int) else float(v) for k, v in dict(intrinsics).items()}


def save_checkpoint(path: Path, checkpoint: dict) -> None:
    """Writes ``checkpoint`` atomically: serialised in memory, then written and renamed by
    ``files.write_atomically``, so a full disk is a CheckpointError and ``path`` keeps the
    previous checkpoint (torch.save writing to the file fails inside its C++ writer and
    leaves the partial file behind)."""
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    try:
        write_atomically(path, buffer.getbuffer())
    except OSError as e:
        raise CheckpointError(write_failure(
            e, "the other checkpoints are kept", "(a run resumes from its last.pt)",
            path)) from e


# Checkpoints written before torch_version was stored as a str hold torch's version
# string, a str subclass: the one non-plain type inference loading allows.
_SAFE_GLOBALS = [TorchVersion]
REQUIRED_KEYS = ("model_config", "model", "resolution", "intrinsics")


def _archive_problem(path: Path) -> str | None:
    """What is wrong with the zip archive torch.save writes, or None. torch.load reads a
    damaged tensor record without noticing; zipfile checks every record's CRC-32."""
    try:
        with zipfile.ZipFile(path) as archive:
            bad = archive.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as e:
        return (f"is not a whole PyTorch checkpoint archive ({e}): it is truncated, or not "
                "a checkpoint at all")
    if bad is not None:
        return f"is corrupt: its record {bad} fails its checksum"
    return None


def load_checkpoint(path, map_location="cpu", trusted: bool = False) -> dict:
    """Loads a checkpoint written by ``train`` or ``export_checkpoint``; a CheckpointError
    that names the file if it is missing, truncated, corrupt or not a checkpoint.

    It is loaded with ``torch.load(weights_only=True)``: tensors and plain values only, so
    a shared file cannot run code. ``trusted`` unpickles in full, for resuming a run's own
    ``last.pt`` (runs begun before random states were stored as lists hold numpy arrays)
    and for exporting: use it only on files you made."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    problem = _archive_problem(path)
    if problem:
        raise CheckpointError(f"checkpoint {path} {problem}. Copy it again; a run's own "
                              "last.pt can be deleted to train that run from the start.")
    try:
        if trusted:
            checkpoint = torch.load(path, map_location=map_location, weights_only=False)
        else:
            with torch.serialization.safe_globals(_SAFE_GLOBALS):
                checkpoint = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        code = [] if trusted else _code_in(path)
        if not code:
            raise CheckpointError(f"checkpoint {path} cannot be unpickled: it is corrupt "
                                  f"({_torch_reason(e)})") from e
        raise CheckpointError(
            f"checkpoint {path} holds code ({', '.join(code)}), not only weights and plain "
            "metadata: it will not be loaded, since loading it could run that code. If it is "
            "a run of your own, export_checkpoint(path, new_path) writes a plain copy.") from e
    except Exception as e:  # torch's readers raise RuntimeError, EOFError, KeyError, ...
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(e).__name__}: "
                              f"{_torch_reason(e)}): it is corrupt") from e
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a sepn_drake checkpoint (no format "
                              f"{CHECKPOINT_FORMAT!r})")
    missing = [k for k in REQUIRED_KEYS if k not in checkpoint]
    if missing:
        raise CheckpointError(f"checkpoint {path} is incomplete: it lacks {missing}")
    return checkpoint


def _first_line(error: BaseException) -> str:
    return (str(error).strip().splitlines() or [""])[0][:200]


def _code_in(path: Path) -> list[str]:
    """The classes and functions a whole checkpoint archive's pickle names beyond what
    ``weights_only=True`` loads (read without unpickling: torch disassembles it), by their
    Python 3 names (pickle protocol 2 writes some by their Python 2 ones, subprocess as
    commands); [] where there are none or the pickle cannot be read."""
    try:
        with torch.serialization.safe_globals(_SAFE_GLOBALS):
            found = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:  # a damaged pickle: not code, corrupt
        return []
    names = []
    for name in sorted(found):
        module, _, attr = name.rpartition(".")
        module, attr = _compat_pickle.NAME_MAPPING.get((module, attr), (module, attr))
        names.append(f"{_compat_pickle.IMPORT_MAPPING.get(module, module)}.{attr}")
    return names


def _torch_reason(error: BaseException) -> str:
    """The first line of what torch says is wrong, without its advice to load with
    ``weights_only=False`` (which would run any code the file holds)."""
    text = str(error)
    if "WeightsUnpickler error:" in text:
        text = text.split("WeightsUnpickler error:", 1)[1]
    text = text.replace(torch.serialization.UNSAFE_MESSAGE, "").replace(
        "Weights only load failed.", "")
    return (text.strip().splitlines() or [""])[0].strip()[:200]


def plain(value, key: str = "checkpoint"):
    """``value`` as dicts, lists, str, int, float, bool, None and tensors only (what
    ``weights_only=True`` loads with no allowlist): tuples become lists, numpy values
    Python ones; a CheckpointError names a key holding anything else."""
    if value is None or isinstance(value, torch.Tensor) or type(value) in (bool, int, float):
        return value
    if isinstance(value, str):
        return str(value)  # e.g. torch.__version__, a TorchVersion
    if isinstance(value, (np.generic, np.ndarray)):
        return value.tolist()
    if isinstance(value, dict):
        return {k: plain(v, f"{key}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v, f"{key}[{i}]") for i, v in enumerate(value)]
    raise CheckpointError(f"{key} holds a {type(value).__name__}, which an inference "
                          "checkpoint cannot hold")


def export_checkpoint(src, dst) -> Path:
    """Writes an inference-only copy of a checkpoint you trust (it is unpickled in full):
    no optimizer, scheduler or random states (a third of the size), and only plain types,
    so that ``load_model`` loads it with ``weights_only=True``. It still describes itself,
    as shipped in the repository, but cannot resume training. ``dst`` may be ``src``."""
    checkpoint = load_checkpoint(src, trusted=True)
    for key in ("optimizer", "scheduler", "rng"):
        checkpoint.pop(key, None)
    checkpoint.setdefault("exported_from", {"path": str(src),
                                            "iteration": checkpoint.get("iteration")})
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(dst, plain(checkpoint))
    return dst


def check_checkpoint(checkpoint: dict, resolution=None, intrinsics=None, where="") -> None:
    """Raises ``CheckpointMismatch`` if the checkpoint's resolution or camera differs."""
    if resolution is not None and tuple(resolution) != tuple(checkpoint["resolution"]):
        raise CheckpointMismatch(
            f"checkpoint {where} was trained at {checkpoint['resolution'][0]}x"
            f"{checkpoint['resolution'][1]}, but this setting is {resolution[0]}x"
            f"{resolution[1]}")
    if intrinsics is not None:
        want, have = intrinsics_dict(intrinsics), checkpoint["intrinsics"]
        diff = {k: (have.get(k), v) for k, v in want.items()
                if have.get(k) is None or not math.isclose(have[k], v, rel_tol=1e-6)}
        if diff:
            raise CheckpointMismatch(
                f"checkpoint {where} was trained with another camera: "
                + ", ".join(f"{k} {a} (checkpoint) vs {b} (here)" for k, (a, b) in diff.items()))


def load_model(path, resolution=None, intrinsics=None, device="cpu"):
    """Rebuilds the model a checkpoint describes, in eval mode; returns (model, checkpoint).
    The file is loaded with ``weights_only=True`` (``load_checkpoint``).

    Given the resolution and/or intrinsics of the setting it is for, refuses a checkpoint
    trained for another."""
    checkpoint = load_checkpoint(path, map_location=device)
    check_checkpoint(checkpoint, resolution, intrinsics, where=str(path))
    return model_from_checkpoint(checkpoint, path).to(device), checkpoint


def model_from_checkpoint(checkpoint: dict, path) -> torch.nn.Module:
    """The model a loaded checkpoint describes, in eval mode (``path`` names it in errors):
    for callers that read the checkpoint's metadata first and load the file once."""
    try:
        model = build_model(ModelConfig(**checkpoint["model_config"]))
        model.load_state_dict(checkpoint["model"])
    except (TypeError, RuntimeError) as e:  # unknown settings; weights of other shapes
        raise CheckpointError(f"checkpoint {path} does not hold the model it describes "
                              f"({_first_line(e)})") from e
    return model.eval()
