"""s2r_lightning.budget: the env step a budget ends at and the action repeat it is counted in."""

from __future__ import annotations

from pathlib import Path

from s2r_lightning.budget import final_step, run_action_repeat, task_action_repeat
from s2r_lightning.envs import default_action_repeat


def test_a_budget_ends_at_its_last_whole_policy_step() -> None:
    assert final_step(100000, 8) == 100000
    assert final_step(100000, 3) == 99999
    assert final_step(7, 8) == 0


def test_the_action_repeat_comes_from_an_override_then_the_task_config_then_the_domain() -> None:
    assert task_action_repeat("cartpole_swingup") == 8  # conf/task/cartpole_swingup.yaml (PlaNet's)
    assert task_action_repeat("cup_catch", ["seed=1"]) == 4
    assert task_action_repeat("cup_catch", ["task.action_repeat=2"]) == 2
    # no task config of its own: the domain's default, as the training CLI resolves it
    assert task_action_repeat("hopper_stand") == default_action_repeat("hopper")


def test_a_run_directory_says_its_action_repeat(tmp_path: Path) -> None:
    (tmp_path / "config.yaml").write_text("task:\n  name: cup_catch\n  action_repeat: 4\n")
    assert run_action_repeat(tmp_path) == 4
    (tmp_path / "config.yaml").write_text("task:\n  name: hopper_stand\n  action_repeat: null\n")
    assert run_action_repeat(tmp_path) == default_action_repeat("hopper")  # null: the domain's, as the env resolves it


def test_ranks_in_lockstep_move_the_total_by_ranks_x_repeat() -> None:
    from omegaconf import OmegaConf

    from s2r_lightning.budget import config_ranks

    assert final_step(100000, 4, ranks=3) == 99996  # cup_catch on 3 GPUs
    assert final_step(100000, 8, ranks=8) == 99968
    assert config_ranks(OmegaConf.create({"devices": 4, "num_nodes": 2})) == 8
    assert config_ranks(OmegaConf.create({"devices": "auto", "num_nodes": 1})) == 1
