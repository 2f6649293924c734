"""update_profile: FLOPs by kind, the part each profiled op falls in, shares and the breakdown."""

from __future__ import annotations

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from s2r_lightning import update_profile as up
from s2r_lightning.nets.encoder import PixelEncoder


def test_flops_by_kind_counts_convs_forward_and_backward_and_the_fc() -> None:
    enc = PixelEncoder((9, 24, 24))
    b = 2
    convs = [2 * 9 * 32 * 9 * 11**2] + [2 * 32 * 32 * 9 * s**2 for s in (9, 7, 5)]
    fc = 2 * 32 * 5**2 * 50
    with FlopCounterMode(display=False) as counter:
        enc(torch.zeros(b, 9, 24, 24, dtype=torch.uint8)).sum().backward()
    flops = up.flops_by_kind(counter)
    # backward: input and weight grads (2x forward), the first layer's weight grad only
    assert flops["conv"] == (sum(convs) + 2 * sum(convs) - convs[0]) * b
    assert flops["gemm"] == 3 * fc * b  # fc forward, its input and weight grads


@pytest.mark.parametrize(("name", "shapes", "part"), [
    ("aten::mkldnn_convolution", [[8, 9, 84, 84]], "conv"),
    ("aten::convolution_backward", [[8, 32, 41, 41]], "conv"),
    ("aten::_slow_conv2d_forward", [[8, 9, 84, 84]], "conv"),  # no native kernel (bf16 on AVX2)
    ("aten::_slow_conv2d_backward", [[8, 32, 41, 41]], "conv"),
    ("aten::addmm", [[1024], [128, 1024], [1024, 1024]], "gemm"),
    ("aten::mm", [[128, 50], [50, 1024]], "gemm"),
    ("aten::index_select", [[10000, 84], [1000]], "augment"),
    ("aten::copy_", [[128, 9, 84, 84], [128, 9, 84, 84]], "cast_copy"),
    ("aten::_to_copy", [[50, 39200]], "cast_copy"),
    ("aten::_fused_adam_", [[], []], "adam"),
    ("aten::_foreach_lerp_", [[], []], "ema"),
    ("aten::clamp_min", [[128, 32, 41, 41], []], "conv_map_elementwise"),
    ("aten::clamp_min", [[128, 1024], []], "other_ops"),
    ("aten::native_layer_norm", [[128, 50]], "other_ops"),
    ("autograd::engine::evaluate_function: AddmmBackward0", [], "other_ops"),
])
def test_op_part(name: str, shapes: list, part: str) -> None:
    assert up.op_part(name, shapes) == part


def test_shares_split_a_run_into_parts_that_sum_to_one() -> None:
    x, w = torch.randn(64, 256), torch.randn(256, 256)
    img = torch.randn(4, 3, 32, 32)
    conv = torch.nn.Conv2d(3, 8, 3)

    def run() -> None:
        for _ in range(3):
            torch.mm(x, w)
            torch.relu(conv(img))

    s = up.shares(run)
    assert set(s) == set(up.PARTS)
    assert sum(s.values()) == pytest.approx(1.0)
    assert s["gemm"] > 0 and s["conv"] > 0 and s["conv_map_elementwise"] > 0 and s["adam"] == 0


def test_breakdown_prices_the_rest_and_the_rates() -> None:
    shares = dict.fromkeys(up.PARTS, 0.0) | {"conv": 0.5, "gemm": 0.25, "python": 0.25}
    b = up.breakdown(800.0, shares, {"conv": 40e9, "gemm": 2e9}, gemm_gflops=200.0, encoder_model_ms=600.0)
    assert b["profile_ms"]["conv"] == 400.0 and b["rest_ms"] == 200.0 and b["encoder_share"] == 0.75
    assert b["conv_gflops"] == pytest.approx(100.0)  # 40 GFLOP in 0.4 s
    assert b["conv_fraction_of_gemm"] == pytest.approx(0.5)
    assert b["update_fraction_of_gemm"] == pytest.approx(0.25)  # 40 GFLOP over the whole 0.8 s
    assert b["gemm_gflops_in_update"] == pytest.approx(10.0)
