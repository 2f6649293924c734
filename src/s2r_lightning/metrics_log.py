"""Metric accumulation on the device: sums per key, one host transfer per log row.

Also tracks non-finite losses without a per-update host sync: each watched loss keeps, on the
device, the env step at which it first went non-finite; `flush()` raises if any did. Under DDP
(`across_ranks`) the check is collective, so a loss that went non-finite on one rank stops every
rank at the same point.

Why not torchmetrics' MeanMetric here: its `compute()` is one host sync (and under DDP one
all-reduce) per metric, and an update logs 20-40 metrics; this accumulator stacks every mean into
one tensor and moves it to the host once per row. The logged training metrics are rank 0's (each
rank's losses are of its own batch; parameters are identical across ranks). A cross-rank mean of
the training metrics is a candidate for a later change (one all_reduce of the stacked tensor).
"""

from __future__ import annotations

import torch

from s2r_lightning import ddp


class NonFiniteLossError(RuntimeError):
    """A loss became NaN or infinite; the message names the loss and the env step."""


class MetricAccumulator:
    def __init__(self) -> None:
        self._sums: dict[str, torch.Tensor] = {}
        self._counts: dict[str, int] = {}
        self._first_bad: dict[str, torch.Tensor] = {}
        #: check finiteness over every rank (DDP; set once the process group exists). Every rank
        #: watches the same losses in the same order, so their stacks line up.
        self.across_ranks = False

    def add(self, metrics: dict[str, torch.Tensor]) -> None:
        """Accumulate detached scalar tensors (no sync)."""
        for key, value in metrics.items():
            v = value.detach().float()
            if key in self._sums:
                self._sums[key] = self._sums[key] + v
                self._counts[key] += 1
            else:
                self._sums[key] = v.clone()
                self._counts[key] = 1

    def watch(self, name: str, loss: torch.Tensor, *, env_step: int) -> None:
        """Record on the device the first env step at which `loss` is not finite (no sync)."""
        bad = ~torch.isfinite(loss.detach())
        prev = self._first_bad.get(name)
        if prev is None:
            prev = torch.full((), -1, dtype=torch.long, device=loss.device)
        self._first_bad[name] = torch.where(bad & (prev < 0), env_step, prev)

    def _first_bad_steps(self, names: list[str], local: bool) -> torch.Tensor:
        """(len(names),) long: each loss's first non-finite env step, -1 where none; over every
        rank unless `local` (collective then)."""
        steps = torch.stack([self._first_bad[n] for n in names])
        return ddp.earliest_across_ranks(steps) if self.across_ranks and not local else steps

    def check(self, local: bool = False) -> None:
        """Raise NonFiniteLossError naming the first loss that went non-finite (one host sync).
        `local`: this rank's losses only (a point the other ranks do not reach together)."""
        names = list(self._first_bad)
        if names:
            self._raise_if_bad(names, self._first_bad_steps(names, local).tolist())

    @staticmethod
    def _raise_if_bad(names: list[str], steps: list[float]) -> None:
        bad = [(step, i) for i, step in enumerate(steps) if step >= 0]
        if bad:  # the earliest; at one env step, the loss computed first in an update
            step, i = min(bad)
            raise NonFiniteLossError(f"non-finite {names[i]} at env step {int(step)}; run stopped")

    def flush(self) -> dict[str, float] | None:
        """Check finiteness and return the means since the last flush, in one host transfer."""
        if not self._sums:
            self.check()
            return None
        keys, names = list(self._sums), list(self._first_bad)
        # One transfer for the row and the non-finite watch. Env steps stay exact as float64.
        parts = [(self._sums[k] / self._counts[k]).double() for k in keys]
        if names:
            parts += list(self._first_bad_steps(names, local=False).double())
        values = torch.stack(parts).tolist()
        self._raise_if_bad(names, values[len(keys):])
        self._sums.clear()
        self._counts.clear()
        return dict(zip(keys, values[: len(keys)], strict=True))

    # A checkpoint carries the partial sums, so a resumed run writes the same rows as one that
    # never stopped (no extra row at the checkpoint step).
    def state_dict(self) -> dict[str, object]:
        return {"sums": dict(self._sums), "counts": dict(self._counts), "first_bad": dict(self._first_bad)}

    def to(self, device: torch.device | str) -> None:
        """Move the partial sums and the non-finite watch to `device`. A resume restores them
        before Lightning moves the module to its GPU, where they must live for `flush`'s stack."""
        self._sums = {k: v.to(device) for k, v in self._sums.items()}
        self._first_bad = {k: v.to(device) for k, v in self._first_bad.items()}

    def load_state_dict(self, state: dict[str, object], device: torch.device) -> None:
        self._sums = {k: v.to(device) for k, v in state["sums"].items()}  # type: ignore[union-attr]
        self._counts = dict(state["counts"])  # type: ignore[arg-type]
        self._first_bad = {k: v.to(device) for k, v in state["first_bad"].items()}  # type: ignore[union-attr]
