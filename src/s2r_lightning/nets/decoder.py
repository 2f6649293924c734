"""SAC-AE's pixel decoder: feature vector -> reconstructed (preprocessed) stacked frames.

The mirror image of `ConvTrunk`: an fc up to the trunk's last feature map, (num_layers - 1)
stride-1 3x3 transposed convolutions, then one stride-2 transposed convolution back to the
encoder's input size. The output is linear (no sigmoid): the target is `preprocess_obs`'s
dequantised frames in [-0.5, 0.5), regressed with an MSE.
"""

from __future__ import annotations

import torch
from torch import nn

from s2r_lightning.nets.encoder import conv_out_size
from s2r_lightning.nets.init import weight_init
from s2r_lightning.precision import encoder_autocast


def output_padding_for(image_size: int, num_layers: int) -> int:
    """The output_padding of the last (stride-2) transposed conv that makes the decoder's output
    exactly `image_size` wide: 0 for odd sizes, 1 for even ones (the encoder's stride-2 conv
    drops the last row of an even input; a padding-free transposed conv always gives odd sizes).

    Raises ValueError for sizes the encoder's convs cannot take (`conv_out_size`) and for
    num_layers < 1: every other size has a padding in {0, 1}, what a stride-2 conv allows.
    """
    if num_layers < 1:
        raise ValueError(f"num_layers: must be >= 1, got {num_layers}")
    before_last = conv_out_size(image_size, num_layers) + 2 * (num_layers - 1)
    pad = image_size - (2 * (before_last - 1) + 3)  # out = (in - 1) * stride + kernel + pad
    assert pad in (0, 1), (image_size, num_layers, pad)  # holds by the arithmetic above
    return pad


class PixelDecoder(nn.Module):
    """(B, feature_dim) float -> (B, out_channels, image_size, image_size) float32.

    fc -> ReLU -> (num_layers - 1) x [ConvT(nf, nf, 3, s1) -> ReLU] -> ConvT(nf, C, 3, s2).

    Precision follows the encoders' policy (`set_encoder_precision` sets `compute_dtype` and
    `channels_last` through the `follows_encoder_precision` hook): with bf16 the fc and the
    transposed convs run under bf16 autocast (fp32 master weights), and the output is always
    cast back to fp32 so the reconstruction loss is computed in fp32.
    """

    #: set_encoder_precision gives this module compute_dtype / channels_last (see nets.encoder).
    follows_encoder_precision = True

    def __init__(
        self,
        out_channels: int,
        image_size: int,
        *,
        feature_dim: int = 50,
        num_layers: int = 4,
        num_filters: int = 32,
    ) -> None:
        super().__init__()
        for name, value in (
            ("out_channels", out_channels), ("feature_dim", feature_dim), ("num_filters", num_filters),
        ):
            if value < 1:
                raise ValueError(f"{name}: must be >= 1, got {value}")
        pad = output_padding_for(image_size, num_layers)
        self.image_size, self.num_filters = image_size, num_filters
        self.start_size = conv_out_size(image_size, num_layers)  # the encoder trunk's last map
        self.fc = nn.Linear(feature_dim, num_filters * self.start_size**2)
        layers: list[nn.Module] = []
        for _ in range(num_layers - 1):
            layers += [nn.ConvTranspose2d(num_filters, num_filters, 3, stride=1), nn.ReLU()]
        layers.append(
            nn.ConvTranspose2d(num_filters, out_channels, 3, stride=2, output_padding=pad)
        )
        self.deconvs = nn.Sequential(*layers)
        self.compute_dtype: torch.dtype | None = None
        self.channels_last = False
        self.apply(weight_init)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """(B, feature_dim) -> (B, C, image_size, image_size), float32 and NCHW-contiguous."""
        with encoder_autocast(h.device, self.compute_dtype):
            x = torch.relu(self.fc(h))
            x = x.view(-1, self.num_filters, self.start_size, self.start_size)
            if self.channels_last:
                # Activations in NHWC, the convolution kernels' native layout. The weights are
                # left NCHW: autocast makes a fresh bf16 copy of them per call anyway, and the
                # kernels re-lay those (a few thousand values) far cheaper than the activations.
                x = x.contiguous(memory_format=torch.channels_last)
            rec = self.deconvs(x)
        # One copy back to fp32 NCHW (a no-op in fp32 without channels_last): the MSE and
        # everything after it stay fp32 whatever the encoder precision.
        return rec.to(torch.float32, memory_format=torch.contiguous_format)
