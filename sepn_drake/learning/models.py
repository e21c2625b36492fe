"""SE3-Pose-Nets (Byravan et al., ICRA 2018) and the paper's baselines, in one readable file.

Read top to bottom: the configuration; the building blocks (the conv encoder, the mask
decoder, small MLPs, mask sharpening, the transform layer of eq. (4)); then the three model
families, all built on the same ``Encoder`` and ``Decoder``:

- ``SE3PoseNet`` ("sepn"): encoder -> masks M_t and K poses P_t; a pose transition net
  predicts per-part deltas D_t = h_trans(P_t, u_t); X_{t+1} = h_tfm(X_t, M_t, D_t).
- ``SE3Net`` ("se3net"): masks and deltas straight from (X_t, u_t); no pose space.
- ``FlowNet`` ("flow"): per-point 3D flow regressed directly.

A "_ja" suffix adds the robot's joint angles as an input (to the pose head, or next to the
control). Points are (B, 3, H, W) XYZ images in the camera frame (metres); transforms are
(B, K, 3, 4) matrices [R | t] in the camera frame.

Precision (``precision.py``): the convolutions may run under bf16 autocast; the vector
heads, the SE(3) maths and the transform layer always run in fp32 (small pose deltas
deserve it).
"""

import dataclasses

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..config import NUM_JOINTS
from ..sim import se3_torch
from .precision import full_precision

KINDS = ("sepn", "sepn_ja", "se3net", "se3net_ja", "flow", "flow_ja")
CHANNELS = {"narrow": (8, 16, 32, 64, 128), "wide": (32, 64, 128, 256, 256)}
KERNELS = (9, 7, 5, 3, 3)
EMBED = 256  # width of the control / joint-angle embeddings and of the FC layers


@dataclasses.dataclass
class ModelConfig:
    # One of KINDS.
    kind: str = "sepn"
    # Encoder channel widths: "narrow" (8..128) or "wide" (32..256, the paper's).
    channels: str = "narrow"
    # Number of parts K, background included.
    num_parts: int = 8
    # Input resolution; the fully connected layers depend on it.
    height: int = 60
    width: int = 80
    # Size of the control vector u_t, and of the joint-angle vector for "_ja" kinds.
    num_joints: int = NUM_JOINTS
    # Mask normalisation: "power" (the paper's sharpening schedule) or "softmax".
    masks: str = "power"
    # Power sharpening, with c the training iteration:
    # noise sigma = min(c * noise_rate, noise_max), power p = min(1 + c * power_rate, power_max).
    noise_rate: float = 1.0 / 125000
    noise_max: float = 0.1
    power_rate: float = 1.0 / 500
    power_max: float = 100.0
    # SE3-Pose-Nets' pose head: "fc" (the paper's: FC layers on the flattened bottleneck) or
    # "keypoints" (beyond the paper: spatial soft-argmax 3D keypoints, after deep spatial
    # autoencoders (Finn et al. 2016), join the bottleneck; see KeypointHead).
    pose_head: str = "fc"
    keypoints: int = 32
    # Flow nets: where the control (and joint angles) enter the decoder: "bottleneck" (the
    # original's; 1x2 cells at 60x80) or "every_scale" (beyond the paper: also a per-channel
    # scale and shift of every decoder map, so flow can be a product of control and pixel).
    control_fusion: str = "bottleneck"

    @property
    def family(self) -> str:
        return self.kind.removesuffix("_ja")

    @property
    def joint_angles(self) -> bool:
        return self.kind.endswith("_ja")

    def validate(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"model kind {self.kind!r} is not one of {KINDS}")
        if self.channels not in CHANNELS:
            raise ValueError(f"channels {self.channels!r} is not one of {tuple(CHANNELS)}")
        if self.pose_head not in ("fc", "keypoints"):
            raise ValueError(f"pose_head {self.pose_head!r} is not 'fc' or 'keypoints'")
        if self.keypoints < 1:
            raise ValueError(f"keypoints must be at least 1, got {self.keypoints}")
        if self.control_fusion not in ("bottleneck", "every_scale"):
            raise ValueError(f"control_fusion {self.control_fusion!r} is not 'bottleneck' or "
                             "'every_scale'")
        if self.masks not in ("power", "softmax"):
            raise ValueError(f"masks {self.masks!r} is not 'power' or 'softmax'")
        if min(self.height, self.width) < 32:
            raise ValueError(f"the encoder halves the input five times: {self.height}x"
                             f"{self.width} is below the minimum 32x32")


def bottleneck_size(height: int, width: int) -> tuple[int, int]:
    """Spatial size after the encoder's five 2x max-pools (floor, as MaxPool2d does)."""
    for _ in KERNELS:
        height, width = height // 2, width // 2
    return height, width


# ----------------------------------------------------------------------------------------
# Building blocks


class Encoder(nn.Module):
    """Five blocks Conv(k, "same") -> MaxPool(2) -> BatchNorm -> PReLU, kernels 9, 7, 5, 3, 3.

    Returns every block's output (for the decoder's skips); the last is the bottleneck.
    """

    def __init__(self, channels: tuple[int, ...], in_channels: int = 3):
        super().__init__()
        blocks, c_in = [], in_channels
        for c, k in zip(channels, KERNELS, strict=True):
            blocks.append(nn.Sequential(
                nn.Conv2d(c_in, c, k, padding=k // 2, bias=False),  # BN supplies the bias
                nn.MaxPool2d(2), nn.BatchNorm2d(c), nn.PReLU(c)))
            c_in = c
        self.blocks = nn.ModuleList(blocks)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        features = []
        for block in self.blocks:
            x = block(x)
            features.append(x)
        return features


def _deconv(c_in: int, c_out: int) -> nn.ConvTranspose2d:
    # Kernel 4 (a multiple of the stride) avoids the checkerboard of kernel-3 deconvolutions.
    return nn.ConvTranspose2d(c_in, c_out, kernel_size=4, stride=2, padding=1)


class Decoder(nn.Module):
    """Bottleneck -> full-resolution map with ``out_channels`` channels.

    A 1x1 conv on the bottleneck, then four stride-2 deconvolutions, each added to the
    encoder map of the same size (skip-add) before BN and PReLU, and a last deconvolution to
    the input resolution. Sizes that are not multiples of 32 work: each deconvolution is told
    its output size (the skip's, or the input's), which picks the output padding.
    """

    def __init__(self, channels: tuple[int, ...], out_channels: int):
        super().__init__()
        c = channels
        self.bottleneck = nn.Sequential(nn.Conv2d(c[4], c[4], 1), nn.PReLU(c[4]))
        self.stage_channels = [c[i] for i in (3, 2, 1, 0)]  # each upsampling stage's width
        self.ups = nn.ModuleList([_deconv(c[i + 1], c[i]) for i in (3, 2, 1, 0)])
        self.norms = nn.ModuleList(
            [nn.Sequential(nn.BatchNorm2d(w), nn.PReLU(w)) for w in self.stage_channels])
        self.out = _deconv(c[0], out_channels)

    def forward(self, features: list[torch.Tensor], size: tuple[int, int],
                film: list[tuple[torch.Tensor, torch.Tensor]] | None = None) -> torch.Tensor:
        """``film``: per upsampling stage a (scale, shift) pair, (B, C_i), applied to that
        stage's map as x * (1 + scale) + shift."""
        x = self.bottleneck(features[-1])
        stages = zip(self.ups, self.norms, reversed(features[:-1]), strict=True)
        for i, (up, norm, skip) in enumerate(stages):
            x = norm(up(x, output_size=skip.shape[-2:]) + skip)
            if film is not None:
                scale, shift = (t[:, :, None, None].to(x.dtype) for t in film[i])
                x = x * (1 + scale) + shift
        return self.out(x, output_size=size)


class KeypointHead(nn.Module):
    """Encoder maps at 1/4 resolution (block 2, plus block 3 upsampled for context) -> N
    attention maps -> per keypoint its expected 3D point (the input points pooled to that
    grid, pixels without depth left out) and its expected image position in [-1, 1]:
    (B, N x 5). A fully connected layer on a 1x2-cell bottleneck cannot place a small link
    precisely; a soft-argmax reads positions at sub-cell precision."""

    def __init__(self, channels: tuple[int, ...], num_keypoints: int):
        super().__init__()
        c_in, hidden = channels[1] + channels[2], 64
        self.convs = nn.Sequential(
            nn.Conv2d(c_in, hidden, 3, padding=1, bias=False), nn.BatchNorm2d(hidden),
            nn.PReLU(hidden),
            nn.Conv2d(hidden, hidden, 3, padding=1, bias=False), nn.BatchNorm2d(hidden),
            nn.PReLU(hidden),
            nn.Conv2d(hidden, num_keypoints, 1))
        self.out_features = 5 * num_keypoints

    def forward(self, features: list[torch.Tensor], points: torch.Tensor) -> torch.Tensor:
        fine = features[1]
        size = fine.shape[-2:]
        coarse = F.interpolate(features[2], size=size, mode="bilinear", align_corners=False)
        logits = self.convs(torch.cat([fine, coarse.to(fine.dtype)], dim=1))
        with full_precision(points):
            points = points.float()
            valid = (points[:, 2:3] > 0).float()
            share = F.adaptive_avg_pool2d(valid, size).clamp_min(1e-6)  # cells with depth
            pooled = F.adaptive_avg_pool2d(points * valid, size) / share
            # A cell without depth gets (almost) no attention: it has no point to offer.
            attention = torch.softmax((logits.float() + share.log()).flatten(2), dim=-1)
            xyz = attention @ pooled.flatten(2).transpose(1, 2)  # (B, N, 3)
            v, u = torch.meshgrid(torch.linspace(-1, 1, size[0], device=points.device),
                                  torch.linspace(-1, 1, size[1], device=points.device),
                                  indexing="ij")
            uv = attention @ torch.stack([u.flatten(), v.flatten()], dim=1)  # (B, N, 2)
            return torch.cat([xyz, uv], dim=2).flatten(1)


def mlp(*sizes: int, last_activation: bool = False, small_last: bool = False) -> nn.Sequential:
    """Linear layers with PReLU between them (and after the last if ``last_activation``).

    ``small_last`` initialises the last layer near zero, so that predicted poses / deltas
    start at the identity transform.
    """
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or last_activation:
            layers.append(nn.PReLU())
    if small_last:
        nn.init.uniform_(layers[-1].weight, -1e-3, 1e-3)
        nn.init.zeros_(layers[-1].bias)
    return nn.Sequential(*layers)


class VectorInputs(nn.Module):
    """The flattened bottleneck, concatenated with 256-d embeddings (FC 128 -> 256, PReLU)
    of the control and/or the joint angles."""

    def __init__(self, flat: int, num_joints: int, control: bool, joint_angles: bool):
        super().__init__()
        self.control = mlp(num_joints, 128, EMBED, last_activation=True) if control else None
        self.joints = mlp(num_joints, 128, EMBED, last_activation=True) if joint_angles else None
        self.out_features = flat + EMBED * (control + joint_angles)

    def forward(self, bottleneck, control=None, joint_angles=None) -> torch.Tensor:
        parts = [bottleneck.flatten(1).float()]
        if self.control is not None:
            parts.append(self.control(control.float()))
        if self.joints is not None:
            parts.append(self.joints(joint_angles.float()))
        return torch.cat(parts, dim=1)


class MaskSharpener(nn.Module):
    """Mask logits (B, K, H, W) -> soft masks that sum to 1 over the K channels.

    "power" is the original's sharpening: sigmoid, plus N(0, sigma) noise while training,
    clamped at 0, raised to the power p, normalised over K; sigma and p grow with the
    training iteration, kept in a buffer (saved with the weights) that the trainer advances
    with ``set_iteration``. It is computed in log space, softmax(p log s) = s^p / sum s^p,
    which gives the same masks without the denormals and underflow of s^p for p up to 100.
    "softmax" is a plain softmax over K.
    """

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.register_buffer("iteration", torch.zeros((), dtype=torch.long))

    def schedule(self) -> tuple[float, float]:
        c, cfg = float(self.iteration), self.config
        return (min(c * cfg.noise_rate, cfg.noise_max),
                min(1.0 + c * cfg.power_rate, cfg.power_max))

    def forward(self, logits: torch.Tensor) -> torch.Tensor:
        logits = logits.float()
        if self.config.masks == "softmax":
            return torch.softmax(logits, dim=1)
        sigma, power = self.schedule()
        if self.training and sigma > 0:
            s = torch.sigmoid(logits) + sigma * torch.randn_like(logits)
            log_s = torch.log(s.clamp_min(1e-30))  # the clamp at 0, in log space
        else:
            log_s = F.logsigmoid(logits)
        return torch.softmax(power * log_s, dim=1)


def set_iteration(model: nn.Module, iteration: int) -> None:
    """Advances the mask-sharpening schedule of ``model`` (if it has masks) to ``iteration``."""
    for m in model.modules():
        if isinstance(m, MaskSharpener):
            m.iteration.fill_(iteration)


def transform_layer(points: torch.Tensor, masks: torch.Tensor,
                    transforms: torch.Tensor) -> torch.Tensor:
    """Eq. (4): x_j' = sum_k m_kj (R_k x_j + T_k).

    points (B, 3, H, W), masks (B, K, H, W), transforms (B, K, 3, 4) -> (B, 3, H, W).
    """
    B, _, H, W = points.shape
    with full_precision(points):  # autocast would run the matmul in bf16: mm-size errors
        x = points.float().flatten(2)[:, None]  # (B, 1, 3, N)
        moved = transforms.float()[..., :3] @ x + transforms.float()[..., 3:]  # (B, K, 3, N)
        return (masks.float().flatten(2)[:, :, None] * moved).sum(1).view(B, 3, H, W)


class PoseTransition(nn.Module):
    """h_trans: (P_t, u_t) -> per-part deltas D_t (camera frame), so that P_{t+1} = D_t P_t.

    Poses (K x 12) and control each go through FC 128 -> FC 256; the two are concatenated
    and go through FC 256 -> FC 128 -> FC K x 6 ([t, axis-angle]; last layer near zero).
    """

    def __init__(self, num_parts: int, num_joints: int):
        super().__init__()
        self.poses = mlp(num_parts * 12, 128, EMBED, last_activation=True)
        self.control = mlp(num_joints, 128, EMBED, last_activation=True)
        self.out = mlp(2 * EMBED, 256, 128, num_parts * 6, small_last=True)

    def forward(self, poses: torch.Tensor, control: torch.Tensor) -> torch.Tensor:
        return self.deltas(self.embed_poses(poses), control)

    def embed_poses(self, poses: torch.Tensor) -> torch.Tensor:
        """The poses' branch alone: a servo embeds its current poses once for all the
        controls it tries (``deltas`` broadcasts a batch-1 embedding over them)."""
        with full_precision(poses):
            return self.poses(poses.float().flatten(1))

    def deltas(self, embedded: torch.Tensor, control: torch.Tensor) -> torch.Tensor:
        """The deltas D_t from embedded poses (B or 1, 256) and controls (B, n)."""
        with full_precision(control):
            h = torch.cat([embedded.expand(len(control), -1),
                           self.control(control.float())], dim=1)
            return se3_torch.pose_to_matrix(self.out(h).view(len(control), -1, 6))


# ----------------------------------------------------------------------------------------
# Models


class _Model(nn.Module):
    """What every model shares: its config, the encoder, and the input-size check."""

    # Whether the control acts only through fp32 layers (heads, SE(3)), so a servo's 1e-3
    # finite difference of the prediction survives bf16 convolutions.
    control_path_fp32 = True

    def __init__(self, config: ModelConfig):
        super().__init__()
        config.validate()
        self.config = config
        ch = CHANNELS[config.channels]
        self.encoder = Encoder(ch)
        h, w = bottleneck_size(config.height, config.width)
        self.flat = ch[-1] * h * w

    def check_input(self, points: torch.Tensor) -> None:
        size = (self.config.height, self.config.width)
        if points.ndim != 4 or points.shape[1] != 3 or tuple(points.shape[-2:]) != size:
            raise ValueError(f"{self.config.kind} model expects points of shape (B, 3, "
                             f"{size[0]}, {size[1]}), got {tuple(points.shape)}")


class SE3PoseNet(_Model):
    """SE3-Pose-Net: encoder (masks + poses), pose transition net, transform layer."""

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        K, n = config.num_parts, config.num_joints
        self.mask_decoder = Decoder(CHANNELS[config.channels], K)
        self.sharpen = MaskSharpener(config)
        self.pose_inputs = VectorInputs(self.flat, n, control=False,
                                        joint_angles=config.joint_angles)
        if config.pose_head == "keypoints":
            # (Bottleneck, keypoints (+ joint angles)) -> FC 256 -> FC 256 -> FC K x 6.
            self.keypoints = KeypointHead(CHANNELS[config.channels], config.keypoints)
            self.pose_head = mlp(self.pose_inputs.out_features + self.keypoints.out_features,
                                 EMBED, EMBED, K * 6, small_last=True)
        else:
            # Flattened bottleneck (+ joint angles) -> FC 256 -> PReLU -> FC K x 6.
            self.keypoints = None
            self.pose_head = mlp(self.pose_inputs.out_features, EMBED, K * 6, small_last=True)
        self.transition = PoseTransition(K, n)

    def _poses(self, features, points, joint_angles) -> torch.Tensor:
        return se3_torch.pose_to_matrix(self.pose_vectors(features, points, joint_angles))

    def pose_vectors(self, features, points, joint_angles) -> torch.Tensor:
        """The pose head's (B, K, 6) [t, axis-angle] from the encoder's ``features``."""
        keypoints = None if self.keypoints is None else self.keypoints(features, points)
        with full_precision(points):
            h = self.pose_inputs(features[-1], joint_angles=joint_angles)
            if keypoints is not None:
                h = torch.cat([h, keypoints], dim=1)
            p = self.pose_head(h)
            return p.view(len(p), -1, 6)

    def poses(self, points: torch.Tensor, joint_angles: torch.Tensor | None = None):
        """The pose path (encoder + pose head, no mask decoder): all the controller needs.

        Returns (B, K, 3, 4) poses.
        """
        self.check_input(points)
        return self._poses(self.encoder(points), points, joint_angles)

    def encode(self, points: torch.Tensor, joint_angles: torch.Tensor | None = None):
        """h_enc: points -> (poses (B, K, 3, 4), masks (B, K, H, W))."""
        self.check_input(points)
        features = self.encoder(points)
        masks = self.sharpen(self.mask_decoder(features, points.shape[-2:]))
        return self._poses(features, points, joint_angles), masks

    def forward(self, batch: dict) -> dict:
        x, x_next = batch["points"], batch["next_points"]
        self.check_input(x)
        B = len(x)
        # One encoder pass over X_t and X_{t+1} together; only M_t is decoded (M_{t+1} is
        # discarded in the paper).
        both = torch.cat([x, x_next])
        features = self.encoder(both)
        joint_angles = None
        if self.config.joint_angles:
            joint_angles = torch.cat([batch["joint_angles"], batch["next_joint_angles"]])
        poses, next_poses = self._poses(features, both, joint_angles).split(B)
        masks = self.sharpen(self.mask_decoder([f[:B] for f in features], x.shape[-2:]))
        deltas = self.transition(poses, batch["control"])
        flow = transform_layer(x, masks, deltas) - x.float()
        return {"flow": flow, "masks": masks, "poses": poses, "next_poses": next_poses,
                "deltas": deltas}


class SE3Net(_Model):
    """SE3-Net (prior work): masks and per-part deltas from (X_t, u_t[, q_t]); no poses."""

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        K, n = config.num_parts, config.num_joints
        self.mask_decoder = Decoder(CHANNELS[config.channels], K)
        self.sharpen = MaskSharpener(config)
        self.inputs = VectorInputs(self.flat, n, control=True, joint_angles=config.joint_angles)
        self.delta_head = mlp(self.inputs.out_features, EMBED, 128, K * 6, small_last=True)

    def forward(self, batch: dict) -> dict:
        x = batch["points"]
        self.check_input(x)
        features = self.encoder(x)
        masks = self.sharpen(self.mask_decoder(features, x.shape[-2:]))
        with full_precision(x):
            h = self.inputs(features[-1], batch["control"], batch.get("joint_angles"))
            deltas = se3_torch.pose_to_matrix(self.delta_head(h).view(len(x), -1, 6))
        flow = transform_layer(x, masks, deltas) - x.float()
        return {"flow": flow, "masks": masks, "deltas": deltas}


class FlowNet(_Model):
    """Flow baseline: the control (and joint angles) are fused into the bottleneck, and the
    decoder regresses 3 channels of per-point flow directly."""

    control_path_fp32 = False  # the control goes through the (bf16) decoder

    def __init__(self, config: ModelConfig):
        super().__init__(config)
        self.inputs = VectorInputs(self.flat, config.num_joints, control=True,
                                   joint_angles=config.joint_angles)
        self.fuse = mlp(self.inputs.out_features, EMBED, self.flat, last_activation=True)
        self.decoder = Decoder(CHANNELS[config.channels], 3)
        self.film = None
        if config.control_fusion == "every_scale":
            # Starts at the identity (scale 0, shift 0): the bottleneck-fused net at step 0.
            self.film = nn.ModuleList(
                mlp(self.inputs.out_features - self.flat, EMBED, 2 * c, small_last=True)
                for c in self.decoder.stage_channels)
        with torch.no_grad():
            self.decoder.out.weight.mul_(0.01)  # start near zero flow
            self.decoder.out.bias.zero_()

    def forward(self, batch: dict) -> dict:
        x = batch["points"]
        self.check_input(x)
        features = self.encoder(x)
        bottleneck = features[-1]
        with full_precision(x):
            h = self.inputs(bottleneck, batch["control"], batch.get("joint_angles"))
            z = self.fuse(h)
            film = None if self.film is None else [
                layer(h[:, self.flat:]).chunk(2, dim=1) for layer in self.film]
        features[-1] = bottleneck + z.view(bottleneck.shape).to(bottleneck.dtype)
        return {"flow": self.decoder(features, x.shape[-2:], film).float()}


def build_model(config: ModelConfig) -> nn.Module:
    config.validate()
    return {"sepn": SE3PoseNet, "se3net": SE3Net, "flow": FlowNet}[config.family](config)
