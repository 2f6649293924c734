"""Pixel and state encoders: observation -> feature vector.

The pixel encoder is split into `convs` (shared, tied between actor and critic as in RAD) and a
`head` (fc -> LayerNorm) so the actor can own its head while reusing the critic's conv trunk.
"""

from __future__ import annotations

import torch
from torch import nn

from s2r_lightning import compilation
from s2r_lightning.nets.init import weight_init
from s2r_lightning.precision import encoder_autocast


def conv_out_size(size: int, num_layers: int) -> int:
    """Spatial size after one stride-2 and (num_layers - 1) stride-1 3x3 valid convolutions."""
    out = (size - 3) // 2 + 1
    for _ in range(num_layers - 1):
        out -= 2
    if out <= 0:
        raise ValueError(f"image size {size} too small for {num_layers} conv layers")
    return out


class ConvTrunk(nn.Module):
    """RAD's conv stack: 3x3 convs, 32 filters, strides 2,1,1,1, ReLU. Input uint8 or float.

    forward: (B, C, H, W) uint8 in [0, 255] -> (B, num_filters * h * w), float32, or bf16 when
    `compute_dtype` is bf16 (set by `set_encoder_precision`; weights stay fp32 masters).
    `channels_last`: the input (and the weights, once set) in NHWC, oneDNN's / cuDNN's native
    layout for convolutions; the flattened output keeps the NCHW order the fc was built for.
    `compiled`: run through a process-wide torch.compile twin (trainer.compile, compilation.py).
    """

    def __init__(self, in_channels: int, image_size: int, *, num_layers: int = 4, num_filters: int = 32) -> None:
        super().__init__()
        # In-place ReLUs: a conv's backward needs its input, never its output, so the ReLU may
        # overwrite it (the same bits, no second conv-map buffer to allocate and fill per layer).
        layers: list[nn.Module] = [nn.Conv2d(in_channels, num_filters, 3, stride=2), nn.ReLU(inplace=True)]
        for _ in range(num_layers - 1):
            layers += [nn.Conv2d(num_filters, num_filters, 3, stride=1), nn.ReLU(inplace=True)]
        self.net = nn.Sequential(*layers)
        self.out_dim = num_filters * conv_out_size(image_size, num_layers) ** 2
        self.compute_dtype: torch.dtype | None = None
        self.channels_last = False
        self.compiled = False
        self.apply(weight_init)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return compilation.call(ConvTrunk.eager_forward, self.compiled, self, obs)

    def eager_forward(self, obs: torch.Tensor) -> torch.Tensor:
        with encoder_autocast(obs.device, self.compute_dtype):
            return self.net(self.scaled_input(obs)).flatten(1)

    def scaled_input(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) uint8 or float in [0, 255] -> obs / 255 as the first conv takes it: in
        `compute_dtype` (else fp32) and in NHWC with `channels_last`. Never the caller's tensor
        (the division is in place on a fresh copy)."""
        if self.compute_dtype is not None and obs.dtype == torch.uint8:
            # Cast, divide, then re-lay: the same bits as dividing in fp32 and letting autocast
            # cast (every uint8 is exact in bf16 and CPU / CUDA bf16 division rounds its fp32
            # quotient), but one copy fewer and the NCHW -> NHWC transpose moves 2-byte values
            # (5-14 % of a bf16 update on a 2-core CPU, docs/benchmarks.md).
            x = obs.to(self.compute_dtype).div_(255.0)
            return x.contiguous(memory_format=torch.channels_last) if self.channels_last else x
        # fp32 (exact for uint8; a float input would lose digits in a bf16 cast before the
        # division); autocast casts it for the first conv. The dtype and layout change are one copy.
        fmt = torch.channels_last if self.channels_last else torch.preserve_format
        return obs.to(torch.float32, memory_format=fmt, copy=True).div_(255.0)


class FeatureHead(nn.Module):
    """fc -> LayerNorm [-> tanh]. (B, in_dim) -> (B, feature_dim).

    RAD, CURL and DBC use the LayerNorm output; SAC-AE and DrQ squash it with tanh (`tanh=True`).
    """

    def __init__(self, in_dim: int, feature_dim: int, *, tanh: bool = False) -> None:
        super().__init__()
        self.fc = nn.Linear(in_dim, feature_dim)
        self.ln = nn.LayerNorm(feature_dim)
        self.feature_dim = feature_dim
        self.tanh = tanh
        self.compute_dtype: torch.dtype | None = None
        self.apply(weight_init)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """(B, in_dim) -> (B, feature_dim) float32: the fc may run in bf16, the LayerNorm never
        (its mean / variance over 50 features are what every downstream MLP sees)."""
        with encoder_autocast(h.device, self.compute_dtype):
            y = self.fc(h)
        y = self.ln(y.float())
        return torch.tanh(y) if self.tanh else y


class PixelEncoder(nn.Module):
    """ConvTrunk + FeatureHead. (B, C, H, W) uint8 -> (B, feature_dim).

    `convs` may be passed in to tie the conv weights to another encoder (the actor's trunk is
    the critic's, RAD); the head is always this encoder's own.
    """

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        *,
        feature_dim: int = 50,
        num_layers: int = 4,
        num_filters: int = 32,
        convs: ConvTrunk | None = None,
        feature_tanh: bool = False,
    ) -> None:
        super().__init__()
        if len(obs_shape) != 3 or obs_shape[1] != obs_shape[2]:
            raise ValueError(f"PixelEncoder expects a square (C, H, W) observation, got {obs_shape}")
        self.convs = convs if convs is not None else ConvTrunk(
            obs_shape[0], obs_shape[1], num_layers=num_layers, num_filters=num_filters
        )
        self.head = FeatureHead(self.convs.out_dim, feature_dim, tanh=feature_tanh)
        self.feature_dim = feature_dim

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.convs(obs))


def set_encoder_precision(root: nn.Module, *, bf16: bool, channels_last: bool) -> None:
    """Apply the precision policy to every ConvTrunk / FeatureHead under `root` (online, tied
    actor head, target, aux encoders alike). channels_last also re-lays the conv weights. Any
    other module with a true `follows_encoder_precision` class attribute gets `compute_dtype`
    (bf16 or None) and `channels_last` set and must honour them itself (losses stay fp32)."""
    dtype = torch.bfloat16 if bf16 else None
    for m in root.modules():
        if isinstance(m, ConvTrunk):
            m.compute_dtype, m.channels_last = dtype, channels_last
            fmt = torch.channels_last if channels_last else torch.contiguous_format
            for conv in m.net:
                if isinstance(conv, nn.Conv2d):
                    conv.weight.data = conv.weight.data.contiguous(memory_format=fmt)
        elif isinstance(m, FeatureHead):
            m.compute_dtype = dtype
        elif getattr(m, "follows_encoder_precision", False):  # e.g. SAC-AE's pixel decoder
            m.compute_dtype, m.channels_last = dtype, channels_last


class IdentityEncoder(nn.Module):
    """State SAC: the flattened proprioceptive vector is the feature. (B, D) -> (B, D)."""

    def __init__(self, obs_shape: tuple[int, ...]) -> None:
        super().__init__()
        if len(obs_shape) != 1:
            raise ValueError(f"IdentityEncoder expects a (D,) state observation, got {obs_shape}")
        self.feature_dim = obs_shape[0]
        self.convs = nn.Identity()
        self.head = nn.Identity()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.float()
