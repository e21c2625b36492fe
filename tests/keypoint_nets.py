"""An SE3-Pose-Net with the keypoint pose head for the tests that check it on real weights.

No shipped checkpoint has that head since issue 39 retired `sepn_kp_noisy_cpu_60x80.pt`
(``models/checkpoints/README.md``). ``keypoint_net`` builds one from a shipped depth-only
checkpoint: its trained encoder (weights and batch-norm statistics from its training data),
mask decoder and transition, with a keypoint pose head of its own (``models.KeypointHead``
and the MLP after it, seeded and untrained). The head reads the encoder's inner maps as
the trained one did, so the paths that differ by head (the fast path's folded encoder, the
precisions) see trained features; the head's last layer has the default initialisation,
not the near-zero one training starts from, so the poses follow the image.
"""

import dataclasses

import torch

from sepn_drake.learning.checkpoints import load_model
from sepn_drake.learning.models import build_model


def keypoint_net(path, seed: int = 0) -> torch.nn.Module:
    """The checkpoint at ``path`` (a depth-only SE3-Pose-Net with the "fc" head) with a
    seeded keypoint pose head in place of its own, in eval mode."""
    trained, _ = load_model(path)
    config = dataclasses.replace(trained.config, pose_head="keypoints")
    torch.manual_seed(seed)
    net = build_model(config)
    own = net.state_dict()
    kept = {k: v for k, v in trained.state_dict().items()
            if not k.startswith("pose_head.") and own[k].shape == v.shape}
    missing, unexpected = net.load_state_dict(kept, strict=False)
    assert not unexpected and all(k.startswith(("keypoints.", "pose_head.")) for k in missing)
    net.pose_head[-1].reset_parameters()  # poses that follow the image
    return net.eval()
