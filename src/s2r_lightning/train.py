"""The training command line: compose the config (Hydra), check it, then train.

    python -m s2r_lightning.train task=cup_catch agent=s2r setting=video seed=2 steps=100000
    python -m s2r_lightning.train agent=rad --cfg job        # print the resolved config only
    python -m s2r_lightning.train -m seed=1,2,3               # Hydra sweep (one run per seed)

Lightning and the rest of the training stack (`s2r_lightning.fit`) are imported only once a
run's config has passed validation: `--help`, tab completion and a mistyped value answer
without them.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from omegaconf import DictConfig

from s2r_lightning import sweep_gpus, sweep_jobs
from s2r_lightning.config import (
    CONF_DIR,
    ConfigError,
    help_text,
    preprocess_argv,
    validate,
    without_internal_options,
)
from s2r_lightning.envs.rendering import GLBackendError
from s2r_lightning.errors import ResourceError
from s2r_lightning.metrics_log import NonFiniteLossError
from s2r_lightning.schema import composition_error, missing_option_error

if TYPE_CHECKING:
    import lightning as L


def train(cfg: DictConfig, callbacks: Sequence[L.Callback] = ()) -> dict[str, Any]:
    """Run (or resume) one training run; return its final counters, evaluation history and the
    last evaluation's mean return (`final_return`, None if the run stopped before evaluating).

    `callbacks`: Lightning callbacks added to the project's own (e.g. `ModelCheckpoint` or
    `EarlyStopping` monitoring `eval/episode_return`), after them in hook order. A config that
    fails validation raises ConfigError before Lightning is imported."""
    validate(cfg)
    from s2r_lightning import fit

    return fit.train(cfg, callbacks)


def nonfinite_message(err: Exception, run_dir: Path) -> str:
    """The one-line report of a non-finite loss: the loss, its env step, and the checkpoint left."""
    last = run_dir / "checkpoints" / "last.ckpt"
    kept = f"the last good checkpoint is {last}" if last.exists() else "no checkpoint was written before it"
    return f"error: {err}; {kept}"


def _failed(code: int, line: str, *, quiet: bool = False) -> None:
    """Report a run that ended in an error: one line on stderr (unless `quiet`), then exit `code`;
    as a sweep's job, record it and return (the other jobs run; the sweep's exit says it failed)."""
    if not quiet:
        print(line, file=sys.stderr, flush=True)
    if sweep_jobs.record_failure(code, line):
        return None
    raise SystemExit(code)


def _run_job(cfg: DictConfig) -> float | None:
    """Train a validated config; its final mean return, or None for a stopped or failed sweep job."""
    from lightning.pytorch.utilities.exceptions import SIGTERMException

    from s2r_lightning import fit

    try:
        result = fit.train(cfg)  # validated by the caller
    except SIGTERMException:  # Lightning's exit after a SIGTERM stop (checkpoint written)
        stop = sweep_jobs.ends_sweep_on_stop(signal.SIGTERM)
        if stop:
            print(stop, flush=True)
        if sweep_jobs.record_stop(signal.SIGTERM):
            return None  # a local-launcher job: a result for submitit, the stop in the sweep's summary
        raise
    except (ConfigError, GLBackendError) as err:  # inside Hydra's job: report as one line, exit 2
        return _failed(2, f"error: {err}")
    except NonFiniteLossError as err:  # the last good checkpoint is left as it was
        # every rank stops together: rank 0's line says it once
        return _failed(1, nonfinite_message(err, Path(cfg.run_dir)), quiet=fit.process_rank() > 0)
    except ResourceError as err:  # disk full: named path, space needed, what is intact
        return _failed(1, f"error: {err}")
    stop = sweep_jobs.ends_sweep_on_stop(result["stopped_by"])
    if stop:
        print(stop, flush=True)
        raise SystemExit(0)  # as a single run's clean stop; the jobs after it never start
    if result["stopped_by"] is not None and sweep_jobs.record_stop(result["stopped_by"]):
        return None  # stopped short of its budget: no final return for a sweeper to read
    return result["final_return"]


def _hydra_entry() -> None:
    import hydra

    @hydra.main(version_base=None, config_path=str(CONF_DIR), config_name="train")
    def _main(cfg: DictConfig) -> float | None:
        """Hydra's task function; its value (the final evaluation's mean return) is what a sweeper
        such as Optuna optimises."""
        notice = sweep_gpus.pin_local_sweep_job(cfg)  # before anything starts CUDA
        if notice:
            print(notice, flush=True)
        try:
            validate(cfg)  # a bad value is one line before the training stack is imported
        except ConfigError as err:
            return _failed(2, f"error: {err}")
        return _run_job(cfg)

    # Hydra reports a composition error itself (several lines, exit 1) in run_and_report, before
    # any task runs: the schema's type and key errors become one line and exit 2 instead, for a
    # run, a sweep and --cfg job alike. Other errors keep Hydra's report.
    from hydra._internal import utils as hydra_utils
    from hydra.errors import ConfigCompositionException

    report = hydra_utils.run_and_report

    def run_and_report(func: Any) -> Any:
        def composed() -> Any:
            try:
                return func()
            except ConfigCompositionException as err:
                config_err = composition_error(err) or missing_option_error(err)
                if config_err is None:
                    raise
                print(f"error: {config_err}", file=sys.stderr)
                raise SystemExit(2) from None

        return report(composed)

    hydra_utils.run_and_report = run_and_report
    failures = sweep_jobs.start(sys.argv[1:])
    try:
        _main()
    finally:
        hydra_utils.run_and_report = report
        failed = sweep_jobs.finish(failures)
        if failed is not None:
            print(failed[1], file=sys.stderr, flush=True)
            if sys.exc_info()[1] is None or isinstance(sys.exc_info()[1], SystemExit):
                raise SystemExit(failed[0])  # else the error on its way out keeps its own report


def main() -> None:
    if any(a in ("--help", "-h") for a in sys.argv[1:]):
        print(help_text())
        return
    try:
        sys.argv[1:] = preprocess_argv(sys.argv[1:])
        if {"-sc", "--shell-completion"} & set(sys.argv[1:]) and any(a.startswith("query=") for a in sys.argv[1:]):
            # tab completion: Hydra's candidates without the internal options (agent=_base, task=generic)
            import contextlib
            import io

            out = io.StringIO()
            try:
                with contextlib.redirect_stdout(out):
                    _hydra_entry()
            finally:
                print(without_internal_options(out.getvalue()), end="")
            return
        _hydra_entry()
    except (ConfigError, GLBackendError) as err:  # GL: a task name outside ours is looked up in the suite
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    main()
