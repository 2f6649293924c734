"""A CSV logger that continues a run: Lightning's deletes an existing metrics.csv on start.

On resume the rows up to the checkpoint's env step are kept (rows a killed process wrote after
its last checkpoint are dropped: the resumed run writes them again), and new rows are appended.
"""

from __future__ import annotations

import csv
import os
from typing import Any

from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter


def read_vouched_rows(path: str, keep_until: int) -> tuple[list[str], list[dict[str, str]]]:
    """The header and the rows of `path` up to env step `keep_until`, stopping at the first
    damaged row: a killed writer can leave a partial line, NUL bytes (a crash before the page
    reached the disk) or garbage. Those rows come after the checkpoint's env step anyway."""
    with open(path, "rb") as f:
        text = f.read().decode("utf-8", errors="replace")
    lines = text.split("\n")
    header = next(csv.reader([lines[0].replace("\0", "")]), []) if lines and lines[0] else []
    if "env_step" not in header:
        return [], []  # not even the header survived: the resumed run writes a new file
    rows = []
    for line in lines[1:]:
        if not line or "\0" in line or "\ufffd" in line:
            break
        fields = next(csv.reader([line]), [])
        if len(fields) != len(header):
            break
        row = dict(zip(header, fields, strict=True))
        try:
            step = float(row["env_step"])
        except ValueError:
            break
        if step <= keep_until:
            rows.append(row)
    return header, rows


class _ContinuingWriter(ExperimentWriter):
    def __init__(self, log_dir: str, keep_until_env_step: int | None) -> None:
        self._keep_until = keep_until_env_step
        super().__init__(log_dir=log_dir)

    def _check_log_dir_exists(self) -> None:
        if not os.path.isfile(self.metrics_file_path):
            return
        if self._keep_until is None:  # a new run: train.py refuses to reuse a run directory
            os.remove(self.metrics_file_path)
            return
        keys, rows = read_vouched_rows(self.metrics_file_path, self._keep_until)
        tmp = self.metrics_file_path + ".tmp"
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=keys)
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.metrics_file_path)
        self.metrics_keys = keys


class RunCSVLogger(CSVLogger):
    """CSVLogger writing run_dir/metrics.csv, continuing it when the run resumes."""

    def __init__(self, save_dir: str, *, keep_until_env_step: int | None = None, **kwargs: Any) -> None:
        # Flush every row: Lightning's default flushes when (step + 1) % 100 == 0, and our step is
        # the env step, a multiple of the action repeat: with an even repeat that never happens
        # and metrics.csv stayed empty until the next checkpoint. Rows are few (one per
        # log_every updates, episode or evaluation), so writing each costs nothing.
        kwargs.setdefault("flush_logs_every_n_steps", 1)
        super().__init__(save_dir=save_dir, name="", version="", **kwargs)
        self._keep_until = keep_until_env_step

    @property
    @rank_zero_experiment
    def experiment(self) -> ExperimentWriter:  # type: ignore[override]
        if self._experiment is None:
            self._experiment = _ContinuingWriter(self.log_dir, self._keep_until)
        return self._experiment


#: columns every CSV row carries as its x-axis and context; as TensorBoard scalars they would only
#: draw straight lines against themselves
COUNTER_KEYS = ("env_step", "updates", "episodes")


class RunTensorBoardLogger(TensorBoardLogger):
    """TensorBoard with env steps as the x-axis: the counters are not logged as curves, and the
    resolved run config is written once as hparams (flattened keys)."""

    def log_metrics(self, metrics: dict[str, float], step: int | None = None) -> None:
        super().log_metrics({k: v for k, v in metrics.items() if k not in COUNTER_KEYS}, step=step)


def flat_hparams(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"agent.critic_lr": 0.001, ...}: nested run config -> TensorBoard-friendly scalars / strings."""
    out: dict[str, Any] = {}
    for k, v in config.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flat_hparams(v, key + "."))
        elif isinstance(v, bool | int | float | str) or v is None:
            out[key] = "null" if v is None else v
        else:
            out[key] = str(v)
    return out
