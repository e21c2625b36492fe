"""Pictures of what the station sees: depth, part ids, flow, diagrams."""

import csv
import shutil
import subprocess
from pathlib import Path

import numpy as np

from .sim.baxter_model import PART_NAMES

PART_COLORS = np.array([[0.15, 0.15, 0.18], [0.89, 0.10, 0.11], [0.22, 0.49, 0.72],
                        [0.30, 0.69, 0.29], [0.60, 0.31, 0.64], [1.00, 0.50, 0.00],
                        [1.00, 1.00, 0.20], [0.65, 0.34, 0.16]])


def part_image_rgb(part_ids: np.ndarray) -> np.ndarray:
    return PART_COLORS[np.clip(part_ids, 0, len(PART_COLORS) - 1)]


def save_frame_figure(path, frames, titles) -> None:
    """One row per frame: depth, part ids, flow magnitude (each frame a dict with keys
    'depth' (H, W), 'parts' (H, W), and 'flow' (3, H, W) or 'visible' (H, W))."""
    import matplotlib.pyplot as plt  # only where a figure is drawn: slow to import
    from matplotlib.patches import Patch

    fig, axes = plt.subplots(len(frames), 3, figsize=(11, 3.2 * len(frames)), squeeze=False)
    for row, (frame, title) in enumerate(zip(frames, titles)):
        depth = np.where(np.isfinite(frame["depth"]), frame["depth"], np.nan)
        im = axes[row, 0].imshow(depth, cmap="viridis")
        fig.colorbar(im, ax=axes[row, 0], label="depth (m)")
        axes[row, 1].imshow(part_image_rgb(frame["parts"]))
        third = "3D flow to the next frame"
        if frame.get("flow") is not None:
            magnitude = np.linalg.norm(frame["flow"], axis=0) * 100.0
            im = axes[row, 2].imshow(magnitude, cmap="magma")
            fig.colorbar(im, ax=axes[row, 2], label="|flow| (cm)")
        elif frame.get("visible") is not None:
            axes[row, 2].imshow(frame["visible"], cmap="gray")
            third = "previous frame's pixels seen again"
        axes[row, 0].set_ylabel(title)
        for ax, name in zip(axes[row], ("depth", "part ids", third)):
            ax.set_title(name)
            ax.set_xticks([])
            ax.set_yticks([])
    handles = [Patch(color=PART_COLORS[i], label=name)
               for i, name in enumerate(("background",) + PART_NAMES)]
    fig.legend(handles=handles, loc="lower center", ncol=8, fontsize=8)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save_diagram_drawing(diagram, out_dir: Path, name: str = "diagram") -> list[Path]:
    """Writes the Graphviz source of ``diagram`` and, where Graphviz is installed, SVG+PNG."""
    out_dir = Path(out_dir)
    dot_path = out_dir / f"{name}.dot"
    dot_path.write_text(diagram.GetGraphvizString(max_depth=2))
    written = [dot_path]
    dot = shutil.which("dot")
    if dot is None:
        print(f"Graphviz `dot` is not installed: wrote only {dot_path} "
              "(apt-get install graphviz for SVG/PNG drawings).")
        return written
    for fmt in ("svg", "png"):
        target = out_dir / f"{name}.{fmt}"
        subprocess.run([dot, f"-T{fmt}", str(dot_path), "-o", str(target)], check=True)
        written.append(target)
    return written


def plot_training(run_dir, path) -> None:
    """Training curves of a run directory (train_log.csv, val_log.csv): losses, flow error
    against the zero-flow predictor's, and the smallest per-channel pose variance (a
    collapsing pose space shows as that curve falling to zero); for link-pose grounded runs,
    each link's rotation error against its true pose and the mean translation error."""
    import matplotlib.pyplot as plt  # only where a figure is drawn: slow to import

    run_dir = Path(run_dir)

    def read(name):
        with open(run_dir / name, newline="") as f:
            rows = list(csv.DictReader(f))
        return {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows])
                for k in rows[0]} if rows else {}

    train, val = read("train_log.csv"), read("val_log.csv")
    grounded = "link_rot_deg_1" in val and np.isfinite(val["link_rot_deg_1"]).any()
    fig, axes = plt.subplots(1, 4 if grounded else 3, figsize=(18.5 if grounded else 14, 3.8))
    ax = axes[0]
    for key in ("loss", "loss_3d"):
        if key in train:
            ax.plot(train["iteration"], train[key], label=f"train {key}", alpha=0.6)
    if "loss" in val:
        ax.plot(val["iteration"], val["loss"], "k.-", label="validation loss")
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.legend(fontsize=8)
    ax = axes[1]
    if "flow_error" in val:
        ax.plot(val["iteration"], val["flow_error"], ".-", label="model")
        ax.plot(val["iteration"], val["zero_flow_error"], "--", label="zero flow")
    ax.set_ylabel("flow error (cm^2 per moving pixel)")
    ax.set_xlabel("iteration")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax = axes[2]
    for key in sorted(k for k in val if k.startswith("pose_var_") and k[9:].isdigit()):
        ax.plot(val["iteration"], val[key], label=f"channel {key[9:]}", lw=1)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("pose variance over validation frames")
    ax.legend(fontsize=7, ncol=2)
    if grounded:
        ax = axes[3]
        names = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
        for j, name in enumerate(names, start=1):
            ax.plot(val["iteration"], val[f"link_rot_deg_{j}"], label=f"{name} (deg)", lw=1)
        ax.plot(val["iteration"], val["link_trans_cm"], "k--", label="translation (cm)")
        ax.set_yscale("log")
        ax.set_xlabel("iteration")
        ax.set_ylabel("error against the true link pose")
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
