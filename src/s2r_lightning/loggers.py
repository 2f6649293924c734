"""Run loggers, all with env steps as the x-axis: CSV, TensorBoard and (optional) Weights & Biases.

RunCSVLogger continues a run: Lightning's deletes an existing metrics.csv on start. On resume the
rows up to the checkpoint's env step are kept (rows a killed process wrote after its last
checkpoint are dropped: the resumed run writes them again), and new rows are appended.
RunWandbLogger continues the same W&B run on resume (its id is kept in run_dir/wandb_run_id).
"""

from __future__ import annotations

import csv
import os
from collections.abc import Mapping
from typing import Any

from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.fabric.utilities.rank_zero import rank_zero_only
from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger, WandbLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter

from s2r_lightning.errors import ConfigError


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


#: run_dir/WANDB_ID_FILE holds the W&B run id: a resumed run (resume=last / auto) continues it
WANDB_ID_FILE = "wandb_run_id"
WANDB_MISSING = "logger=wandb needs the wandb package; allowed: pip install '.[wandb]'"


class RunWandbLogger(WandbLogger):
    """Weights & Biases with env steps as every curve's x-axis.

    `env_step` is declared the step metric (define_metric) instead of being passed as wandb's own
    `step`: that one must only grow, so the rows a resumed run writes again from its checkpoint's
    env step would be dropped. The other counters are not logged as curves (as in TensorBoard).
    The resolved run config is logged once per process (nested, as W&B shows it), the run id
    is kept in run_dir/wandb_run_id, and the run is finished when training ends.
    """

    def __init__(self, *, run_config: dict[str, Any], id_file: str, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._wandb_init.pop("anonymous", None)  # Lightning's default; wandb warns it does nothing
        self._run_config = run_config
        self._id_file = id_file

    @property
    @rank_zero_experiment
    def experiment(self) -> Any:
        if self._experiment is None:
            import wandb

            run = wandb.init(**self._wandb_init)
            run.define_metric("env_step", hidden=True)
            run.define_metric("*", step_metric="env_step", step_sync=True)
            run.config.update(self._run_config, allow_val_change=True)
            tmp = self._id_file + ".tmp"
            with open(tmp, "w") as f:
                f.write(f"{run.id}\n")
            os.replace(tmp, self._id_file)
            self._experiment = run
        return self._experiment

    @rank_zero_only
    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:  # type: ignore[override]
        row = {k: v for k, v in metrics.items() if k not in COUNTER_KEYS}
        if step is not None:
            row["env_step"] = step
        self.experiment.log(row)

    @rank_zero_only
    def finalize(self, status: str) -> None:
        super().finalize(status)
        if self._experiment is not None:  # a later train() in this process starts its own run
            self._experiment.finish(exit_code=0 if status in ("success", "finished") else 1)
            self._experiment = None


def new_wandb_id() -> str:
    """A fresh run id as W&B makes them: 8 characters of [a-z0-9]."""
    import secrets
    import string

    return "".join(secrets.choice(string.ascii_lowercase + string.digits) for _ in range(8))


def wandb_logger(config: dict[str, Any], *, resuming: bool) -> RunWandbLogger:
    """The W&B logger of a resolved run config with a `logger.wandb` block (conf/logger/wandb.yaml).

    A resumed run reuses the id stored in run_dir (resume="allow"), so its curves continue; a new
    run gets a new id. Raises ConfigError when wandb is not installed (an optional extra)."""
    try:
        import wandb
    except ImportError:
        raise ConfigError(WANDB_MISSING) from None
    w = config["logger"].get("wandb") or {}
    run_dir = os.path.abspath(str(config["run_dir"]))
    id_file = os.path.join(run_dir, WANDB_ID_FILE)
    run_id = None
    if resuming and os.path.isfile(id_file):
        with open(id_file) as f:
            run_id = f.read().strip() or None
    group = w.get("group") or f"{config['task']['name']}/{config['agent']['name']}/{config['setting']['name']}"
    return RunWandbLogger(
        run_config=config, id_file=id_file,
        project=w.get("project") or "s2r-lightning", entity=w.get("entity"),
        mode=w.get("mode") or "offline", group=group, tags=list(w.get("tags") or []),
        name=w.get("name") or os.path.basename(run_dir.rstrip(os.sep)),
        save_dir=os.path.abspath(str(w["dir"])) if w.get("dir") else run_dir,
        id=run_id or new_wandb_id(), resume="allow",
        # quiet: where the run's files go, not wandb's closing history / summary printout (the
        # run's own eval lines and summary say that); WANDB_SILENT=true silences it all
        settings=wandb.Settings(quiet=True),
    )
