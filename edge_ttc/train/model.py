"""The network: filterbank tensor -> time to collision and impact point (paper §III-C).

Read it top to bottom: config, the integer stem, the body, the heads.

The input is the filterbank's uint8 tensor (C × S × S: 20 × 112 × 112 with the bundled profiles'
4×4-pixel cells, 20 × 240 × 240 with the paper's 2×2), scaled inside the model. Seven
convolutions, two 2× max-pools and ELU, as in the paper; widths and strides are chosen for the
runtime's 1 ms budget on a 2-core CPU:

- the **stem** is a 4×4 stride-4 convolution whose weights are integers by construction
  (symmetric, per output channel, |q| ≤ ``stem_qmax``, trained with a straight-through
  estimator). At the edge it runs as one integer matrix product over the 4×4 patches that the
  filterbank readout writes directly (``layout="patch4"``), so the input is never cast to
  float. Sums of 320 products of ≤ 255 × 127 stay below 2**24, so the float32
  convolution used in training computes exactly the same integers. ``stem_qmax`` = 64 (new
  models) lets the export use onnxruntime's fast uint8 × int8 kernel, which on x86 without VNNI
  adds pairs of products in a saturating int16: 2 · 255 · 64 = 32 640 fits, 2 · 255 · 127 does
  not (the export falls back to the slower exact uint8 × uint8 kernel for 127);
- the **body** works on the stem's S/4 × S/4 map and smaller: max-pool, four 3×3 and one 1×1
  convolution, a second max-pool and a stride-2 convolution, ending on an S/32 map (4×4 at
  S = 112, 8×8 at 240);
- the **heads** read the flattened last map (not a global average: where the object is in the
  image is what the impact point depends on) through one shared hidden layer: τ (seconds, a
  regression), and logits over the 4 R bins and 12 θ bins;
- optional **keypoints** (``keypoints`` = K > 0): the first K channels of the second
  convolution (S/8 × S/8, before its pool) each become a spatial softmax whose expected x, y
  join the hidden layer's input ("spatial soft-argmax", Levine et al., *End-to-end training of
  deep visuomotor policies*, JMLR 2016). A learned centroid keeps the sub-cell position that
  the max-pools and the stride-2 convolution drop, and channels that follow different
  filterbank time constants place the object now and some milliseconds ago: its motion.

- an optional **symmetry ensemble** at inference (``ensemble``): the readout mirrored and
  rotated by each element of a group the physics respects (``train/symmetry.py``; the ball's
  crop and gravity along the optical axis give all eight of the square's), each copy run
  through the network, θ mapped back, and the answers averaged: test-time augmentation
  with the augmentation the network was trained with. Training and validation see one pass.

``ModelConfig`` is stored in every checkpoint, so export and evaluation rebuild the model from
the checkpoint alone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from edge_ttc.errors import ConfigError
from edge_ttc.train.symmetry import ELEMENTS, check_profile, theta_map, transform

STEM_KERNEL = 4
INT8_MAX = 127
TAU_OUTPUTS = ("linear", "exp")
U8S8_EXACT_QMAX = 64  # 2 · 255 · 64 = 32 640 <= 32 767: a saturating int16 pair sum is exact


@dataclass(frozen=True)
class ModelConfig:
    in_channels: int = 20
    input_size: int = 240  # H = W of the readout crop
    stem_channels: int = 12
    widths: tuple[int, int, int, int, int] = (16, 24, 32, 48, 48)  # c1, c2, c3, c4 (stride 2), c5
    head_channels: int = 32  # the 1×1 convolution before the heads
    hidden: int = 64
    n_r: int = 4
    n_theta: int = 12
    tau_scale_s: float = 0.05  # the τ output is tau_scale_s × (network value): O(1) targets
    # "linear": τ = tau_scale_s · z (older checkpoints); "exp": τ = tau_scale_s · exp(z). τ
    # spans two decades (a ball: 5-350 ms) and the metric is relative; with exp a step in z is
    # the same relative change of τ everywhere, so a relative loss pulls equally hard on every
    # readout (linear: s/τ times harder near impact), and τ is positive by construction.
    tau_output: str = "linear"
    # Constant x, y maps (−1…1) appended to the first 30×30 map (CoordConv). Convolutions are
    # translation-equivariant and max-pooling drops the phase inside a cell, so without them
    # the heads know where the object is only to the 8×8 cell, and near the image centre, where
    # a far dart appears, one cell spans 90° of θ. 0 = off (checkpoints made before this).
    coord_channels: int = 0
    keypoints: int = 0  # spatial soft-argmax readouts (see above); 0 = off (older checkpoints)
    input_scale: float = 1.0 / 255.0
    # Largest stem weight magnitude. 127 (int8, what checkpoints without the key were trained
    # with) or <= U8S8_EXACT_QMAX, which the fast integer kernel sums exactly (see above).
    stem_qmax: int = INT8_MAX
    # Inference averaged over this group of symmetries (train.symmetry.ELEMENTS: "none",
    # "flip_x", "d2", "d4"); no parameters, so it can be set on a trained checkpoint at export.
    ensemble: str = "none"

    def __post_init__(self) -> None:
        if self.input_size % (STEM_KERNEL * 4):
            raise ConfigError(f"input_size {self.input_size} must be a multiple of 16")
        if len(self.widths) != 5 or min(self.widths) <= 0:
            raise ConfigError(f"widths must be 5 positive channel counts, got {self.widths}")
        if self.coord_channels not in (0, 2):
            raise ConfigError(f"coord_channels must be 0 or 2, got {self.coord_channels}")
        if not 0 <= self.keypoints <= self.widths[1]:
            raise ConfigError(f"keypoints must be 0..{self.widths[1]} (the second convolution's "
                              f"channels), got {self.keypoints}")
        if self.tau_output not in TAU_OUTPUTS:
            raise ConfigError(f"tau_output must be one of {list(TAU_OUTPUTS)}, "
                              f"got {self.tau_output!r}")
        if self.ensemble not in ELEMENTS:
            raise ConfigError(f"ensemble must be one of {list(ELEMENTS)}, got {self.ensemble!r}")
        if not 1 <= self.stem_qmax <= INT8_MAX:
            raise ConfigError(f"stem_qmax must be 1..{INT8_MAX}, got {self.stem_qmax}")

    @property
    def final_size(self) -> int:
        """Side of the last feature map: /4 stem, /2 pool, /2 pool, /2 stride (ceil)."""
        return -(-self.input_size // 32)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["widths"] = list(self.widths)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"unknown model config keys: {sorted(unknown)}")
        d = dict(d)
        if "widths" in d:
            d["widths"] = tuple(d["widths"])
        return cls(**d)


def int8_weights(w: torch.Tensor, qmax: int = INT8_MAX) -> tuple[torch.Tensor, torch.Tensor]:
    """Symmetric per-output-channel quantisation to |q| <= qmax: (integer weights as float,
    scale)."""
    scale = w.detach().abs().flatten(1).amax(dim=1).clamp_min(1e-12) / qmax
    q = torch.round(w / scale.view(-1, 1, 1, 1)).clamp(-qmax, qmax)
    return q, scale


class IntStem(nn.Module):
    """4×4 stride-4 convolution with int8 weights over the raw uint8 tensor (uint8 or float).

    y = (Σ q·w_int) · (s_w · input_scale) + b, the same arithmetic the exported integer matmul
    does. Training sees the rounded weights; gradients pass straight through the rounding.
    """

    def __init__(self, in_channels: int, out_channels: int, input_scale: float,
                 qmax: int = INT8_MAX):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(out_channels, in_channels, STEM_KERNEL, STEM_KERNEL))
        self.bias = nn.Parameter(torch.zeros(out_channels))
        self.input_scale = input_scale
        self.qmax = qmax
        nn.init.kaiming_uniform_(self.weight, a=5**0.5)

    def quantised(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(int8 weights (C_out, C_in, 4, 4), per-channel multiplier, bias) for export."""
        q, scale = int8_weights(self.weight, self.qmax)
        return q.to(torch.int8), (scale * self.input_scale).float(), self.bias.detach().float()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x``: (N, C, H, W), uint8 or float -> (N, C0, H/4, W/4)."""
        q, scale = int8_weights(self.weight, self.qmax)
        w_int = self.weight / scale.view(-1, 1, 1, 1)
        w_int = w_int + (q - w_int).detach()  # straight-through estimator
        # The 4×4 stride-4 convolution as one matrix product over non-overlapping patches:
        # twice as fast as torch's convolution here (forward and backward), and the same
        # exact integers (every partial sum is an integer below 2**24, so the order of the
        # sum does not matter). The patches are gathered in (row, column, channel) order from
        # a channels-last view: the inner copies then move runs of C bytes, not of 4, which
        # took a 64 × 20 × 112 × 112 batch's stem from 80 to 54 ms (forward and backward).
        n, c, h, w = x.shape
        gh, gw, k = h // STEM_KERNEL, w // STEM_KERNEL, STEM_KERNEL
        patches = (x.permute(0, 2, 3, 1).reshape(n, gh, k, gw, k, c).permute(0, 1, 3, 2, 4, 5)
                   .reshape(n * gh * gw, k * k * c).float())
        acc = patches @ w_int.permute(0, 2, 3, 1).reshape(w_int.shape[0], -1).t()
        acc = acc.view(n, gh, gw, -1).permute(0, 3, 1, 2)
        mult = (scale * self.input_scale).view(1, -1, 1, 1)
        return acc * mult + self.bias.view(1, -1, 1, 1)


def coord_maps(side: int) -> torch.Tensor:
    """(1, 2, side, side): x then y of each cell centre, from −1 to 1."""
    v = torch.linspace(-1.0, 1.0, side)
    return torch.stack([v.view(1, -1).expand(side, side), v.view(-1, 1).expand(side, side)])[None]


def soft_argmax(logits: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
    """(N, K, H, W) logits, (H·W, 2) coordinates -> (N, 2K): each map's softmax-weighted x, y."""
    n, k = logits.shape[:2]
    weights = torch.softmax(logits.reshape(n, k, -1), dim=2)
    return (weights @ coords).reshape(n, 2 * k)


def conv3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1)


class TTCNet(nn.Module):
    """uint8 (N, C, 240, 240) -> (τ seconds (N,), R logits (N, 4), θ logits (N, 12))."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        c = config
        c1, c2, c3, c4, c5 = c.widths
        self.stem = IntStem(c.in_channels, c.stem_channels, c.input_scale, c.stem_qmax)
        self.conv1 = conv3(c.stem_channels, c1)
        if c.coord_channels:
            # conv1 over [features, coordinates] = conv1(features) + coord_conv(coordinates);
            # the second term is a constant map that ONNX Runtime folds at load time.
            self.coord_conv = nn.Conv2d(c.coord_channels, c1, 3, padding=1, bias=False)
            # not persistent: rebuilt from the config, never in a checkpoint
            self.register_buffer("coords", coord_maps(c.input_size // 8), persistent=False)
        self.conv2 = conv3(c1, c2)
        self.conv3 = conv3(c2, c3)
        self.conv4 = conv3(c3, c4, stride=2)
        self.conv5 = conv3(c4, c5)
        self.conv6 = nn.Conv2d(c5, c.head_channels, 1)
        if c.keypoints:
            grid = coord_maps(c.input_size // 8)[0]  # (2, S/8, S/8): x, y
            self.register_buffer("kp_coords", grid.reshape(2, -1).t().contiguous(),
                                 persistent=False)
        flat = c.head_channels * c.final_size**2 + 2 * c.keypoints
        self.hidden = nn.Linear(flat, c.hidden)
        self.tau_head = nn.Linear(c.hidden, 1)
        self.r_head = nn.Linear(c.hidden, c.n_r)
        self.theta_head = nn.Linear(c.hidden, c.n_theta)

    def body(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Everything after the stem: ``s`` is the stem's pre-activation (N, C0, 60, 60)."""
        return self.after_pool(F.max_pool2d(s, 2))

    def after_pool(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """From the max-pooled stem pre-activation (N, C0, 30, 30) to the outputs.

        Max-pool before ELU: ELU is monotonic, so the result is the same and ELU runs on a
        quarter of the values. The export pools the stem's integer sums before scaling them
        (the scale is positive, so that is the same max), hence this entry point.
        """
        x = self.conv1(F.elu(p))
        if self.config.coord_channels:
            x = x + self.coord_conv(self.coords)
        x = F.elu(x)
        x = self.conv2(x)
        kp = soft_argmax(x[:, :self.config.keypoints], self.kp_coords) \
            if self.config.keypoints else None
        x = F.elu(F.max_pool2d(x, 2))  # 15×15
        x = F.elu(self.conv3(x))
        x = F.elu(self.conv4(x))  # 8×8
        x = F.elu(self.conv5(x))
        x = F.elu(self.conv6(x))
        x = x.flatten(1) if kp is None else torch.cat([x.flatten(1), kp], dim=1)
        h = F.elu(self.hidden(x))
        z = self.tau_head(h).squeeze(1)
        tau = (torch.exp(z) if self.config.tau_output == "exp" else z) * self.config.tau_scale_s
        return tau, self.r_head(h), self.theta_head(h)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.body(self.stem(x))

    @torch.no_grad()
    def predict(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(τ, p(R), p(θ)) with the softmaxes applied, as the exported model returns them:
        with ``ensemble``, the means over the group's transforms of the input (θ bins mapped
        back to the untransformed image)."""
        taus, prs, pts = [], [], []
        for element in ELEMENTS[self.config.ensemble]:
            tau, r, theta = self(transform(x, element))
            back = torch.tensor(theta_map(element, self.config.n_theta))
            taus.append(tau)
            prs.append(torch.softmax(r, dim=1))
            pts.append(torch.softmax(theta, dim=1)[:, back])
        if len(taus) == 1:
            return taus[0], prs[0], pts[0]
        return (torch.stack(taus).mean(0), torch.stack(prs).mean(0), torch.stack(pts).mean(0))

    def with_ensemble(self, mode: str) -> TTCNet:
        """The same weights with inference averaged over ``mode`` (a new module)."""
        net = TTCNet(dataclasses.replace(self.config, ensemble=mode))
        net.load_state_dict(self.state_dict())
        return net.train(self.training)

    def ensembled(self, mode: str | None, profile) -> TTCNet:
        """This network with inference averaged over ``mode`` (None: as its config says), after
        checking that ``profile``'s crop has that symmetry."""
        mode = mode or self.config.ensemble
        check_profile(profile, mode)
        return self if mode == self.config.ensemble else self.with_ensemble(mode)


def count_macs(config: ModelConfig) -> int:
    """Multiply-accumulates of one forward pass (convolutions and linear layers)."""
    c = config
    c1, c2, c3, c4, c5 = c.widths
    s60, s30, s15, s8 = c.input_size // 4, c.input_size // 8, c.input_size // 16, c.final_size
    macs = s60**2 * c.stem_channels * c.in_channels * 16
    macs += s30**2 * 9 * ((c.stem_channels + c.coord_channels) * c1 + c1 * c2)
    macs += s15**2 * 9 * c2 * c3 + s8**2 * 9 * (c3 * c4 + c4 * c5) + s8**2 * c5 * c.head_channels
    macs += s30**2 * c.keypoints * 2  # the soft-argmax weighted sums
    macs += (c.head_channels * s8**2 + 2 * c.keypoints) * c.hidden
    macs += c.hidden * (1 + c.n_r + c.n_theta)
    return macs
