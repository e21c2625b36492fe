"""Training losses (paper eqs. (8)-(9)) and the flow-error metric of Table I.

Shapes: flow and points (B, 3, H, W) in metres; masks of pixels (B, H, W) bool; transforms
(B, K, 3, 4).
"""

import torch

from ..sim import se3_torch


def moving(flow: torch.Tensor, threshold: float) -> torch.Tensor:
    """(B, H, W) pixels whose true motion, summed |flow| over xyz, exceeds ``threshold`` (m)."""
    return flow.abs().sum(1) > threshold


def normalized_3d_loss(pred_flow: torch.Tensor, true_flow: torch.Tensor, visible: torch.Tensor,
                       alpha: float = 0.5, beta: float = 1e-3, motion_threshold: float = 2.5e-3,
                       min_moving: int = 100) -> torch.Tensor:
    """Eq. (8): L_x = 1/N sum_i (x_hat_i - x~_i)^2 / (alpha |f~_i| + beta), averaged over the batch.

    Per point and per dimension (x_hat - x~ = predicted - true flow), summed over the points
    visible at t+1, divided by N, the number of visible points that move (|f~|_1 above
    ``motion_threshold``), at least ``min_moving`` so that pairs where little moves do not
    blow up. (The original code used max(alpha |f~|, 2 beta) as the denominator; this is
    the paper's alpha |f~| + beta.)
    """
    pred_flow, true_flow = pred_flow.float(), true_flow.float()
    err = (pred_flow - true_flow).square() / (alpha * true_flow.abs() + beta)
    err = (err.sum(1) * visible).flatten(1).sum(1)
    n = (moving(true_flow, motion_threshold) & visible).flatten(1).sum(1).clamp_min(min_moving)
    return (err / n).mean()


def pose_consistency_loss(poses: torch.Tensor, deltas: torch.Tensor,
                          next_poses: torch.Tensor, train_deltas: bool = False) -> torch.Tensor:
    """Eq. (9): 0.5 * mean squared difference of the 3x4 matrices of D_t P_t and P_{t+1}.

    By default the deltas D_t are detached, as in the original: the consistency loss shapes
    both encoder passes, and the transition net learns from the 3D loss alone. That lets
    mask channel k carry another part's motion than pose channel k; with grounded poses
    (``link_pose_loss``) ``train_deltas`` also trains the transition on D_k P_k = P_{k+1},
    which ties each channel's delta to its own pose.
    """
    predicted = se3_torch.compose(deltas if train_deltas else deltas.detach(), poses)
    return 0.5 * (predicted - next_poses).square().mean()


def has_depth(points: torch.Tensor) -> torch.Tensor:
    """(B, H, W) pixels with a depth reading (z > 0); the others hold no point."""
    return points[:, 2] > 0


def flow_error_terms(pred_flow: torch.Tensor, true_flow: torch.Tensor, valid: torch.Tensor,
                     threshold: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pair: the summed squared flow error in cm^2 over pixels with depth, and the
    number of those pixels that move (|f~|_1 > ``threshold``, 1 mm)."""
    sq = ((pred_flow.float() - true_flow.float()) * 100).square().sum(1)
    return ((sq * valid).flatten(1).sum(1),
            (moving(true_flow, threshold) & valid).flatten(1).sum(1))


def flow_error(pred_flow: torch.Tensor, true_flow: torch.Tensor, valid: torch.Tensor,
               threshold: float = 1e-3) -> torch.Tensor:
    """Table I's flow error: cm^2 per moving pixel, averaged over the pairs in which some
    pixel moves (NaN if none does). Pixels without depth are ignored.

    Per-pair normalisation is noisy when few pixels move; for a data set, pooling
    ``flow_error_terms`` (total error / total moving pixels) is the steadier summary.
    """
    err, n = flow_error_terms(pred_flow, true_flow, valid, threshold)
    keep = n > 0
    return (err[keep] / n[keep]).mean()


def centroid_grounding_loss(poses: torch.Tensor, masks: torch.Tensor,
                            points: torch.Tensor) -> torch.Tensor:
    """Beyond the paper: ties each part's pose translation t_k to the (detached)
    mask-weighted centroid c_k of its points, mean over parts and pairs of |t_k - c_k|^2.

    The paper's Discussion suggests grounding the pose space; this keeps it from collapsing
    to constants (studies/cpu_recipe). Pixels without depth are ignored; parts covering less
    than one pixel of mask are left out (their centroid is undefined).
    """
    weights = masks.float() * has_depth(points)[:, None]  # (B, K, H, W)
    mass = weights.flatten(2).sum(-1)  # (B, K)
    centroid = torch.einsum("bkn,bin->bki", weights.flatten(2), points.float().flatten(2))
    centroid = (centroid / mass.clamp_min(1)[..., None]).detach()
    sq = (poses[..., :3, 3] - centroid).square().sum(-1)  # (B, K)
    keep = (mass >= 1).float()
    return (sq * keep).sum() / keep.sum().clamp_min(1)


def link_channels(poses: torch.Tensor, link_poses: torch.Tensor):
    """Pose channels 1..L beside the L true link poses, both (B, L, 3, 4) in fp32.

    ``poses`` (B, K, 3, 4) from the encoder, ``link_poses`` (B, L, 4, 4) in the camera
    frame; channel 0 is the background's, so K - 1 >= L.
    """
    L = link_poses.shape[1]
    if poses.shape[1] - 1 < L:
        raise ValueError(f"link-pose grounding needs at least {L + 1} pose channels "
                         f"(background + {L} links), the model has {poses.shape[1]}")
    return poses[:, 1:L + 1].float(), link_poses[:, :, :3, :].float()


def link_pose_distances(poses: torch.Tensor, link_poses: torch.Tensor):
    """Per frame and link, how far pose channel k is from link k's true pose: rotation
    angle (degrees) and translation distance (cm), each (B, L)."""
    P, T = link_channels(poses, link_poses)
    rotation = torch.rad2deg(se3_torch.rotation_angle_between(P[..., :3], T[..., :3]))
    return rotation, (P[..., 3] - T[..., 3]).norm(dim=-1) * 100


def link_pose_errors(poses: torch.Tensor, link_poses: torch.Tensor, length_scale: float):
    """Per-link squared errors between pose channels 1..L and the L true link poses
    (``link_channels``): (B, L) squared rotation (chordal: |R - R*|_F^2) plus squared
    translation in units of ``length_scale`` metres.
    """
    P, T = link_channels(poses, link_poses)
    rot = (P[..., :3] - T[..., :3]).square().sum((-1, -2))
    trans = (P[..., 3] - T[..., 3]).square().sum(-1) / length_scale ** 2
    return rot + trans


def link_pose_loss(poses: torch.Tensor, link_poses: torch.Tensor,
                   length_scale: float = 0.1) -> torch.Tensor:
    """Beyond the paper: grounds the pose space in the links' true poses (privileged
    simulator state, used only in training; the encoder still sees only the point cloud).

    The two probes here and this project's first model learned pose spaces that could not
    see the wrist (sensitivity 0.07-0.16 for w0/w2): rolls about the forearm axis barely
    change the 3D loss at 60x80, so nothing in the paper's losses asks the poses to
    represent them. True link poses are an exact solution of the SE3-Pose-Net equations
    (their deltas move each link's points), so grounding channel k in link k's pose
    constrains the solution without conflicting with the 3D and consistency losses.
    Mean over links and pairs of ``link_pose_errors``.
    """
    return link_pose_errors(poses, link_poses, length_scale).mean()


def pose_difference_loss(poses: torch.Tensor, next_poses: torch.Tensor,
                         link_poses: torch.Tensor, next_link_poses: torch.Tensor,
                         length_scale: float = 0.1) -> torch.Tensor:
    """Beyond the paper (privileged link poses, a training aid): ties the change of pose
    channels 1..L between the two frames of a pair to the true links' change, P_{t+s} - P_t
    against X_{t+s} - X_t, as ``link_pose_errors`` measures poses. The absolute link loss
    weighs a pose's error once; this one weighs what the servo reads near a goal, how the
    poses move when the joints move a little.
    """
    P, T = link_channels(poses, link_poses)
    P2, T2 = link_channels(next_poses, next_link_poses)
    d = (P2 - P) - (T2 - T)
    rot = d[..., :3].square().sum((-1, -2))
    trans = d[..., 3].square().sum(-1) / length_scale ** 2
    return (rot + trans).mean()


def mask_label_loss(masks: torch.Tensor, parts: torch.Tensor,
                    points: torch.Tensor) -> torch.Tensor:
    """Beyond the paper: cross-entropy of the masks (B, K, H, W; probabilities over K)
    against the true part ids (B, H, W; 0 background, k = link k), over pixels with depth.

    Ties mask channel k to link k, as ``link_pose_loss`` ties pose channel k; without it
    the 3D loss is free to merge links into one channel (the masks' IoU stays low).
    """
    if int(parts.max()) >= masks.shape[1]:
        raise ValueError(f"part ids up to {int(parts.max())} need at least "
                         f"{int(parts.max()) + 1} mask channels, the model has {masks.shape[1]}")
    valid = has_depth(points)
    p = masks.float().gather(1, parts[:, None].long())[:, 0]
    nll = -torch.log(p.clamp_min(1e-6))
    return (nll * valid).sum() / valid.sum().clamp_min(1)


# The links whose rotation relative to their parent a depth image shows: s1..w1 (links 2-6,
# relative to links 1-5). Link 7 turns by w2, which the image does not show
# (docs/station.md), so a loss on it would ask the encoder to guess.
RELATIVE_LINKS = (1, 2, 3, 4, 5)


def relative_rotations(R: torch.Tensor) -> torch.Tensor:
    """(B, L, 3, 3) rotations of a chain's links in the camera frame -> (B, n, 3, 3), the
    rotation of each link of ``RELATIVE_LINKS`` in its parent's frame, R_{k-1}^T R_k: what
    joint k alone turns (up to the link's fixed offset)."""
    child = list(RELATIVE_LINKS)
    parent = [k - 1 for k in child]
    return R[:, parent].transpose(-1, -2) @ R[:, child]


def relative_link_loss(poses: torch.Tensor, link_poses: torch.Tensor) -> torch.Tensor:
    """Beyond the paper (privileged link poses): each joint's rotation counted once.

    In the camera frame a link's rotation holds every joint above it, so the shoulder's
    error appears in all seven terms of ``link_pose_loss`` and w0's in three; here pose
    channel k's rotation relative to channel k-1 is tied to link k's relative to link k-1
    (chordal, mean over the links of ``RELATIVE_LINKS`` and the batch), so the forearm
    roll weighs as much as the shoulder."""
    P, T = link_channels(poses, link_poses)
    d = relative_rotations(P[..., :3]) - relative_rotations(T[..., :3])
    return d.square().sum((-1, -2)).mean()


def relative_link_distances(poses: torch.Tensor, link_poses: torch.Tensor) -> torch.Tensor:
    """Per frame and joint of ``RELATIVE_LINKS``, the angle (degrees, (B, J)) between pose
    channel k's rotation relative to channel k-1 and link k's relative to link k-1: what
    ``relative_link_loss`` penalises, as an error to read."""
    P, T = link_channels(poses, link_poses)
    return torch.rad2deg(se3_torch.rotation_angle_between(relative_rotations(P[..., :3]),
                                                          relative_rotations(T[..., :3])))


def link_metric_loss(poses: torch.Tensor, link_poses: torch.Tensor,
                     share: float = 0.5) -> torch.Tensor:
    """Beyond the paper (privileged link poses): a pose space that cannot fold a joint.

    Over every pair (i, j) of the batch's frames (far apart: frames of different motions)
    and each link of ``RELATIVE_LINKS``, the chordal distance between the encoder's
    relative rotations of frames i and j may not fall below ``share`` times the true one's:
    the mean of relu(share * d_true - d_pred)^2. A false minimum, the pose space giving
    nearly one pose to two configurations far apart in one joint, is exactly what it
    penalises; a pose space that is merely finer than the truth costs nothing."""
    P, T = link_channels(poses, link_poses)
    Rp, Rt = relative_rotations(P[..., :3]), relative_rotations(T[..., :3])
    B = Rp.shape[0]
    if B < 2:
        return Rp.sum() * 0.0
    i, j = torch.triu_indices(B, B, offset=1, device=Rp.device)
    d_pred = (Rp[i] - Rp[j]).square().sum((-1, -2)).clamp_min(1e-12).sqrt()
    d_true = (Rt[i] - Rt[j]).square().sum((-1, -2)).sqrt()
    return torch.relu(share * d_true - d_pred).square().mean()
