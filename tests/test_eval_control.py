"""Training control driven by evaluation: callback metrics, best.ckpt, target return, Lightning's
ModelCheckpoint / EarlyStopping on eval/episode_return, and the value the entry point returns."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from helpers import TINY, compose_cfg
from lightning.pytorch.callbacks import EarlyStopping, ModelCheckpoint
from s2r_lightning.callbacks import Evaluation

from s2r_lightning.config import ConfigError, validate
from s2r_lightning.train import train

STATE = ["agent=state_sac", "env.episode_length=40", "steps=160", "eval.every=40", "checkpoint.every=80"]


def eval_rows(run_dir: Path) -> list[tuple[int, float]]:
    with (run_dir / "eval.csv").open() as f:
        return [(int(r["env_step"]), float(r["return_mean"])) for r in csv.DictReader(f)]


def ckpt_state(path: Path) -> dict[str, Any]:
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    state = next(v for k, v in ckpt["callbacks"].items() if k.startswith("EnvStepCheckpoint"))
    return {"env_step": int(ckpt["counters"]["env_steps"]), **state}


def scripted_returns(monkeypatch: pytest.MonkeyPatch, score: Any) -> None:
    """Evaluation returns `score(env_step)` instead of playing episodes: a chosen curve."""
    def fake(self: Evaluation, pl_module: Any) -> dict[str, float]:
        step = pl_module.counters.total_env_steps
        result = {"mean": float(score(step)), "std": 0.0}
        self.history.append({"env_step": float(step), **result})
        self._last_eval_step = step
        return result

    monkeypatch.setattr(Evaluation, "evaluate", fake)


def test_best_checkpoint_follows_the_best_evaluation_and_its_state_knows_it(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    # cartpole's dense reward: the evaluations differ, so "best" is a choice (cup_catch's are all 0)
    out = train(compose_cfg([*TINY, *STATE, "task=cartpole_swingup", f"run_dir={run_dir}", "checkpoint.save_best=true"]))
    rows = eval_rows(run_dir)
    # the random-action phase (10 policy steps x action repeat 8) runs past 40 in one go: no row there
    assert [s for s, _ in rows] == [0, 80, 120, 160] and len({r for _, r in rows}) > 1
    best_step, best_value = max(rows, key=lambda r: (r[1], -r[0]))  # the first of equal maxima
    state = ckpt_state(run_dir / "checkpoints" / "best.ckpt")
    assert state["env_step"] == best_step
    assert state["best_step"] == best_step and state["best_return"] == pytest.approx(best_value, rel=1e-5)
    assert out["final_return"] == pytest.approx(rows[-1][1], rel=1e-5)


def test_best_checkpoint_links_a_periodic_one_and_is_written_alone_otherwise(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rising, falling = tmp_path / "rising", tmp_path / "falling"
    scripted_returns(monkeypatch, lambda step: step)
    train(compose_cfg([*TINY, *STATE, f"run_dir={rising}", "checkpoint.save_best=true"]))
    best, last = rising / "checkpoints" / "best.ckpt", rising / "checkpoints" / "last.ckpt"
    assert os.path.samefile(best, last)  # the final evaluation is the best: no second write
    # the periodic checkpoint at 80 was written after its evaluation became the best: a resume
    # from it must not let a worse later evaluation replace best.ckpt
    assert ckpt_state(rising / "checkpoints" / "step_000000080.ckpt")["best_step"] == 80
    scripted_returns(monkeypatch, lambda step: -step)
    train(compose_cfg([*TINY, *STATE, f"run_dir={falling}", "checkpoint.save_best=true"]))
    state = ckpt_state(falling / "checkpoints" / "best.ckpt")
    assert state["env_step"] == 0 and state["best_step"] == 0  # the untrained policy scored best
    assert not (falling / "checkpoints" / "step_000000000.ckpt").exists()


def test_no_best_checkpoint_unless_asked(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    train(compose_cfg([*TINY, *STATE, f"run_dir={run_dir}"]))
    assert (run_dir / "checkpoints" / "last.ckpt").exists()
    assert not (run_dir / "checkpoints" / "best.ckpt").exists()


def test_target_return_stops_at_the_first_evaluation_reaching_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    run_dir = tmp_path / "run"
    scripted_returns(monkeypatch, lambda step: step / 10)
    out = train(compose_cfg([*TINY, *STATE, f"run_dir={run_dir}", "eval.target_return=8"]))
    assert out["counters"]["env_steps"] == 80  # returns 0, 4, 8: stop at 80 of 160
    assert out["final_return"] == 8.0
    assert ckpt_state(run_dir / "checkpoints" / "last.ckpt")["env_step"] == 80
    assert "reached eval.target_return=8" in capsys.readouterr().out
    # the checkpoint at the stopping step came after the last metrics row: no partial sums in it
    ckpt = torch.load(run_dir / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert ckpt["metric_sums"]["counts"] == {}
    with (run_dir / "metrics.csv").open() as f:
        updates = [r for r in csv.DictReader(f) if r.get("train/critic_loss")]
    assert float(updates[-1]["env_step"]) == 80.0


def test_lightning_model_checkpoint_and_early_stopping_see_the_evaluation(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    run_dir = tmp_path / "run"
    # 0, 40, 80 improve; 120 and 160 do not: patience 2 stops at 160 of a 400-step budget
    scripted_returns(monkeypatch, lambda step: min(step, 80))
    best = ModelCheckpoint(dirpath=tmp_path / "mc", monitor="eval/episode_return", mode="max", save_top_k=1,
                           every_n_train_steps=1, filename="best")
    stop = EarlyStopping(monitor="eval/episode_return", mode="max", patience=2)
    out = train(compose_cfg([*TINY, *STATE, f"run_dir={run_dir}", "steps=400"]), callbacks=[best, stop])
    assert best.best_model_score is not None and float(best.best_model_score) == 80.0
    assert Path(best.best_model_path).exists()
    assert out["counters"]["env_steps"] == 160
    assert "did not improve" in (stop.stopping_reason_message or "")


@pytest.mark.parametrize(("override", "field"), [
    ("eval.target_return=high", "eval.target_return"),
    ("checkpoint.save_best=3", "checkpoint.save_best"),
])
def test_bad_eval_control_values_are_one_line_errors(override: str, field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        validate(compose_cfg([*TINY, override]))


def test_tune_sweep_optimises_the_final_return(tmp_path: Path) -> None:
    """`make tune`'s sweeper on a tiny budget: two Optuna trials, the best value is a trial's final
    evaluation return."""
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
    sweep, runs = tmp_path / "sweep", tmp_path / "runs"
    cmd = [sys.executable, "-m", "s2r_lightning.train", "-m", "hydra/sweeper=tune", "hydra.sweeper.n_trials=2",
           f"hydra.sweep.dir={sweep}", "task=cartpole_swingup", "agent=s2r", *TINY,
           "agent.hidden_dim=16", "agent.aux.latent_dim=8", "agent.aux.hidden_dim=16",
           f"run_dir={runs}/trial_${{hydra:job.num}}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    finals = [eval_rows(runs / f"trial_{i}")[-1][1] for i in range(2)]
    from omegaconf import OmegaConf

    result = OmegaConf.load(sweep / "optimization_results.yaml")
    assert float(result.best_value) == pytest.approx(max(finals), rel=1e-5)
    assert set(result.best_params) == {"agent.critic_lr", "agent.aux.beta.end"}


def test_a_model_checkpoint_without_a_step_trigger_keeps_its_top_k_by_evaluation(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The README's form: no every_n_train_steps. Each evaluation is a validation end for it."""
    run_dir = tmp_path / "run"
    scores = {0: 0.0, 40: 50.0, 80: 30.0, 120: 70.0, 160: 10.0}
    scripted_returns(monkeypatch, lambda step: scores[step])
    top = ModelCheckpoint(dirpath=tmp_path / "mc", monitor="eval/episode_return", mode="max", save_top_k=2,
                          filename="{eval/env_step:.0f}", auto_insert_metric_name=False)
    train(compose_cfg([*TINY, *STATE, f"run_dir={run_dir}"]), callbacks=[top])
    assert sorted(float(v) for v in top.best_k_models.values()) == [50.0, 70.0]
    assert float(top.best_model_score) == 70.0
    saved = sorted(p.name for p in (tmp_path / "mc").iterdir())
    assert saved == ["120.ckpt", "40.ckpt"]  # the two best evaluations' agents, nothing at the end
    assert ckpt_state(tmp_path / "mc" / "120.ckpt")["env_step"] == 120


def test_a_stop_signal_ends_an_evaluation_and_the_resumed_run_plays_it_first(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Ctrl+C in the middle of the evaluation at env step 40 (not a periodic checkpoint step): the
    run stops at once with a checkpoint at 40 and no row for it; the resume evaluates at 40 first,
    and its evaluations equal an uninterrupted run's."""
    import signal

    from s2r_lightning.module import SACModule

    args = [*TINY, *STATE, "trainer.deterministic=true"]
    straight, cut = tmp_path / "straight", tmp_path / "cut"
    train(compose_cfg([*args, f"run_dir={straight}"]))
    real, calls = SACModule.act_numpy, []

    def act(self: SACModule, obs: Any, deterministic: bool = False) -> Any:
        if deterministic and self.counters.total_env_steps == 40:
            calls.append(1)
            if len(calls) == 5:  # the 5th env step of the evaluation's first episode
                os.kill(os.getpid(), signal.SIGINT)
        return real(self, obs, deterministic=deterministic)

    monkeypatch.setattr(SACModule, "act_numpy", act)
    out = train(compose_cfg([*args, f"run_dir={cut}"]))
    assert len(calls) == 5  # no env step of the evaluation after the signal
    assert out["counters"]["env_steps"] == 40 and [s for s, _ in eval_rows(cut)] == [0]
    assert ckpt_state(cut / "checkpoints" / "last.ckpt")["env_step"] == 40
    monkeypatch.setattr(SACModule, "act_numpy", real)
    train(compose_cfg([*args, f"run_dir={cut}", "resume=last"]))
    assert eval_rows(cut) == eval_rows(straight)



def test_a_sigterm_in_the_step0_evaluation_reaches_our_handler_only_and_stops_before_any_update(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """SIGTERM in the middle of the evaluation at env step 0: Lightning's own SIGTERM notifier
    (which broadcasts inside the handler under DDP) never runs, the run stops before its first
    update with nothing written for that evaluation, and a resume plays it first, as an
    uninterrupted run does."""
    import signal

    import lightning as L

    from s2r_lightning.module import SACModule

    args = [*TINY, *STATE, "trainer.deterministic=true"]
    straight, cut = tmp_path / "straight", tmp_path / "cut"
    train(compose_cfg([*args, f"run_dir={straight}"]))
    real, calls, seen = SACModule.act_numpy, [], {}

    def act(self: SACModule, obs: Any, deterministic: bool = False) -> Any:
        if deterministic and self.counters.total_env_steps == 0:
            calls.append(1)
            if len(calls) == 3:
                os.kill(os.getpid(), signal.SIGTERM)
        return real(self, obs, deterministic=deterministic)

    class Watch(L.Callback):
        def on_train_end(self, trainer: L.Trainer, pl_module: Any) -> None:
            seen["lightning_sigterm"] = trainer.received_sigterm
            seen["updates"] = int(pl_module.counters.updates)

    monkeypatch.setattr(SACModule, "act_numpy", act)
    out = train(compose_cfg([*args, f"run_dir={cut}"]), callbacks=[Watch()])
    assert len(calls) == 3  # the evaluation ended at the signal
    assert seen == {"lightning_sigterm": False, "updates": 0}
    assert out["counters"]["env_steps"] == 0
    assert "stopped by SIGTERM before the first update" in capsys.readouterr().out
    assert not (cut / "eval.csv").exists() or eval_rows(cut) == []
    monkeypatch.setattr(SACModule, "act_numpy", real)
    train(compose_cfg([*args, f"run_dir={cut}", "resume=auto"]))
    assert eval_rows(cut) == eval_rows(straight)
