"""Evaluating a saved agent: build.load_module, the CLI's episodes, settings, video and JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from helpers import TINY, compose_cfg

from s2r_lightning import build
from s2r_lightning.module import SACModule
from s2r_lightning.train import train


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp("ev") / "run"
    # cartpole's dense reward: two evaluations that took different actions return different sums
    train(compose_cfg([*TINY, "agent=s2r", "task=cartpole_swingup", f"run_dir={run_dir}", "eval.video=false"]))
    return run_dir


def test_load_module_rebuilds_the_agent(trained: Path) -> None:
    path = trained / "checkpoints" / "last.ckpt"
    module = build.load_module(path)
    ckpt = torch.load(path, weights_only=False, map_location="cpu")
    assert module.aux is not None and module.counters.env_steps == ckpt["counters"]["env_steps"]
    for k, v in module.state_dict().items():
        assert torch.equal(v, ckpt["state_dict"][k]), k
    obs = torch.randint(0, 256, module.obs_shape, dtype=torch.uint8)
    assert module.act(obs, deterministic=True).shape == (module.action_dim,)
    bf16 = build.load_module(path, precision="bf16-mixed")  # keyword overrides
    assert bf16.precision == "bf16-mixed"
    with pytest.raises(NotImplementedError, match="build.load_module"):  # not Lightning's loader
        SACModule.load_from_checkpoint(path)


def test_a_multi_rank_checkpoint_counts_the_env_steps_of_all_its_ranks(trained: Path, tmp_path: Path) -> None:
    ckpt = torch.load(trained / "checkpoints" / "last.ckpt", weights_only=False, map_location="cpu")
    ckpt["counters"]["world_size"] = 2  # as a 2-process DDP run writes it: per-rank counts
    path = tmp_path / "two_ranks.ckpt"
    torch.save(ckpt, path)
    module = build.load_module(path)
    assert module.counters.world_size == 2
    assert module.counters.total_env_steps == 2 * ckpt["counters"]["env_steps"]


def _evaluate(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "s2r_lightning.evaluate", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


def test_cli_evaluates_under_another_setting_and_writes_a_video(trained: Path, tmp_path: Path) -> None:
    proc = _evaluate(str(trained / "checkpoints" / "last.ckpt"), "--episodes", "2", "--setting", "image",
                     "--video", "--upscale", "2", "--out", str(tmp_path), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["episodes"] == 2 and len(result["returns"]) == 2
    assert result["setting"] == "image" and result["trained_setting"] == "default"
    assert result["held_out_backgrounds"] is True  # the built-in evaluation photographs
    assert result["episode_return_mean"] == pytest.approx(sum(result["returns"]) / 2)
    video = Path(result["video"])
    assert video.parent == tmp_path and video.is_file()
    import imageio.v3 as iio

    assert iio.imread(video, index=0).shape[:2] == (64, 64)  # 32 px frames x 2


def test_cli_is_deterministic_and_refuses_non_checkpoints(trained: Path, tmp_path: Path) -> None:
    ckpt = str(trained / "checkpoints" / "last.ckpt")
    a = json.loads(_evaluate(ckpt, "--episodes", "1", cwd=tmp_path).stdout.strip().splitlines()[-1])
    b = json.loads(_evaluate(ckpt, "--episodes", "1", cwd=tmp_path).stdout.strip().splitlines()[-1])
    assert a["returns"] == b["returns"] and a["returns"][0] > 0
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"nope")
    proc = _evaluate(str(bad), cwd=tmp_path)
    assert proc.returncode == 2 and f"not a checkpoint: {bad}" in proc.stderr


def test_evaluation_on_the_training_backgrounds_is_said(tmp_path: Path) -> None:
    assert build.eval_on_train_backgrounds(compose_cfg([*TINY, "setting=image"])) is None  # built-in splits
    assert build.eval_on_train_backgrounds(compose_cfg(TINY)) is None  # no backgrounds
    own = [*TINY, "setting=image", f"setting.background.source_dir={tmp_path}"]
    note = build.eval_on_train_backgrounds(compose_cfg(own))
    assert note is not None and "not held-out" in note and "eval_source_dir" in note
    held_out = [*own, f"setting.background.eval_source_dir={tmp_path / 'val'}"]
    assert build.eval_on_train_backgrounds(compose_cfg(held_out)) is None


def test_a_second_video_takes_a_new_name_and_a_named_file_is_never_replaced(trained: Path, tmp_path: Path) -> None:
    from s2r_lightning.evaluate import main

    ckpt = str(trained / "checkpoints" / "last.ckpt")
    first = main([ckpt, "--episodes", "1", "--video", "--upscale", "1", "--out", str(tmp_path)])
    second = main([ckpt, "--episodes", "1", "--video", "--upscale", "1", "--out", str(tmp_path)])
    assert Path(first["video"]).name == "evaluate_last_default.mp4"
    assert Path(second["video"]).name == "evaluate_last_default_2.mp4" and Path(first["video"]).is_file()
    named = tmp_path / "clip.mp4"
    assert main([ckpt, "--episodes", "1", "--video", "--out", str(named)])["video"] == str(named)
    before = named.read_bytes()
    with pytest.raises(SystemExit) as ex:
        main([ckpt, "--episodes", "1", "--video", "--out", str(named)])
    assert ex.value.code == 2 and named.read_bytes() == before


def test_the_agent_acts_in_the_precision_it_trained_in() -> None:
    from s2r_lightning.build import checkpoint_precision

    assert checkpoint_precision({"module_shapes": {"precision": "bf16-mixed"}}) == "bf16-mixed"
    # older checkpoints: the configured precision, where it is not `auto` (unknown then: fp32)
    assert checkpoint_precision({"module_shapes": {}, "run_config": {"trainer": {"precision": "bf16-mixed"}}}) == "bf16-mixed"
    assert checkpoint_precision({"module_shapes": {}, "run_config": {"trainer": {"precision": "auto"}}}) == "32-true"


@pytest.mark.parametrize("case", ["export", "older_config", "older_networks"])
def test_what_is_not_this_versions_checkpoint_is_one_line(trained: Path, tmp_path: Path, case: str,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    from s2r_lightning.evaluate import main
    from s2r_lightning.policy import export_dict

    path = tmp_path / "x.ckpt"
    ckpt = torch.load(trained / "checkpoints" / "last.ckpt", weights_only=False, map_location="cpu")
    if case == "export":
        torch.save(export_dict(build.load_module(trained / "checkpoints" / "last.ckpt")), path)
        needle = "is an exported policy, not a training checkpoint; allowed:"
    elif case == "older_config":
        del ckpt["run_config"]["agent"]["feature_tanh"]  # a key this version reads
        torch.save(ckpt, path)
        needle = "its stored config has no agent.feature_tanh (written by an older version"
    else:
        ckpt["state_dict"]["critic.encoder.head.ln.weight"] = torch.ones(3)  # a shape of another version
        torch.save(ckpt, path)
        needle = "its parameters do not fit this version's networks"
    with pytest.raises(SystemExit) as ex:
        main([str(path), "--episodes", "1"])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and needle in err and err.count("\n") == 1, err


@pytest.mark.parametrize(("args", "needle"), [
    (["--episodes", "0"], "error: --episodes=0 is invalid; allowed: an integer >= 1"),
    (["--episodes", "abc"], "error: argument --episodes: invalid int value: 'abc'; allowed: see"),
    (["--setting", "fog"], "error: argument --setting: invalid choice: 'fog'"),
    (["--out", "somewhere"], "error: --out is the video's place and there is no --video"),
])
def test_bad_arguments_are_one_line(tmp_path: Path, args: list[str], needle: str, capsys: pytest.CaptureFixture[str]) -> None:
    from s2r_lightning.evaluate import main

    ckpt = tmp_path / "last.ckpt"
    torch.save({"counters": {}, "run_config": {}, "state_dict": {}}, ckpt)
    with pytest.raises(SystemExit) as ex:
        main([str(ckpt), *args])
    err = capsys.readouterr().err
    assert ex.value.code == 2 and err.startswith(needle) and err.count("\n") == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]


def test_a_state_agents_video_is_rendered_by_its_env(tmp_path: Path) -> None:
    from s2r_lightning.evaluate import main

    run_dir = tmp_path / "state"
    train(compose_cfg([*TINY, "agent=state_sac", "task=cartpole_swingup", f"run_dir={run_dir}", "eval.video=false"]))
    result = main([str(run_dir / "checkpoints" / "last.ckpt"), "--episodes", "1", "--video", "--upscale", "1"])
    import imageio.v3 as iio

    video = Path(result["video"])
    assert video.parent == run_dir / "videos"
    assert iio.imread(video, index=0).shape == (32, 32, 3)  # env.image_size
