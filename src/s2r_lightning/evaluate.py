"""Evaluate a saved agent: deterministic episodes, optionally under another background setting.

    python -m s2r_lightning.evaluate CKPT [--episodes 10] [--setting default|image|video]
        [--video] [--upscale 4] [--out DIR] [--seed-offset 200000]

The agent is rebuilt from the run config stored in the checkpoint (`build.load_module`).
The environment is the run's task with its frame size, stack, action repeat, camera and episode
length; `--setting` swaps the background (the generalisation test of the paper's Sec. 5.1: train
on default, evaluate on image / video), using the built-in *evaluation* split of the sources. Its
seed is the run's seed + `--seed-offset` (default 200000: neither the training env nor the
periodic evaluation env of the run). Prints the mean +- std and, as its last line, one JSON object
(`episode_return_mean`, `episode_return_std`, `episodes`, `returns`, ...); with `--video` writes an
mp4 of the first episode (frames upscaled `--upscale` times with nearest neighbour, for viewing):
`--out` is the file (a path ending in .mp4, which must not exist) or its folder (default the run's
videos/), where it is `evaluate_<checkpoint>_<setting>.mp4`, or `..._2.mp4` and on when taken.
The agent acts in the precision it trained in, eagerly.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from s2r_lightning.errors import OneLineParser

SETTINGS = ("default", "image", "video")


def evaluation_config(run_config: dict[str, Any], setting: str | None) -> Any:
    """The run's config with `setting` (its conf/setting/<name>.yaml) swapped in."""
    from omegaconf import OmegaConf

    from s2r_lightning.config import CONF_DIR

    cfg = OmegaConf.create(run_config)
    if setting is not None and setting != cfg.setting.name:
        cfg.setting = OmegaConf.load(CONF_DIR / "setting" / f"{setting}.yaml")
    return cfg


def run_episodes(module: Any, env: Any, episodes: int, record: bool) -> tuple[list[float], list[np.ndarray]]:
    """Deterministic (mean-action) episodes; the frames of the first when `record` (the agent's
    newest frame from pixels; a state agent's env renders one at its frame size)."""
    from s2r_lightning.callbacks.evaluation import _frame_hwc

    pixels = len(env.observation_shape) == 3

    def frame(obs: np.ndarray) -> np.ndarray:
        return _frame_hwc(obs) if pixels else env.render_frame()

    returns, frames = [], []
    for ep in range(episodes):
        step = env.reset()
        total = 0.0
        if ep == 0 and record:
            frames.append(frame(step.obs))
        while not step.last:
            step = env.step(module.act_numpy(step.obs, deterministic=True))
            total += step.reward
            if ep == 0 and record:
                frames.append(frame(step.obs))
        returns.append(total)
    return returns, frames


def video_place(out: Path | None, ckpt: Path) -> tuple[Path, Path | None, str]:
    """(folder, file or None, how to name the place in an error): `out` ending in .mp4 is the file;
    another `out` is the folder; without one, the run's videos/ (a loose checkpoint's: beside it)."""
    if out is not None and out.suffix.lower() == ".mp4":
        return out.parent, out, f"--out={str(out)!r}"
    if out is not None:
        return out, None, f"--out={str(out)!r}"
    parent = ckpt.resolve().parent
    folder = (parent.parent if parent.name == "checkpoints" else parent) / "videos"
    return folder, None, f"the video folder {str(folder)!r} (no --out)"


def free_video_name(folder: Path, ckpt: Path, setting: str) -> Path:
    """`evaluate_<ckpt>_<setting>.mp4` in `folder`, or `..._2.mp4`, `..._3.mp4`, ... where that is
    taken: an evaluation never replaces an earlier one's video."""
    stem, n = f"evaluate_{ckpt.stem}_{setting}", 1
    path = folder / f"{stem}.mp4"
    while path.exists():
        n += 1
        path = folder / f"{stem}_{n}.mp4"
    return path


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = OneLineParser(prog="python -m s2r_lightning.evaluate", description=__doc__.splitlines()[0])
    p.add_argument("ckpt", type=Path, help="a checkpoint written by s2r-lightning (e.g. run_dir/checkpoints/last.ckpt)")
    p.add_argument("--episodes", type=int, default=10, help="deterministic episodes (default 10)")
    p.add_argument("--setting", choices=SETTINGS, default=None, help="background setting (default: the run's)")
    p.add_argument("--video", action="store_true", help="write an mp4 of the first episode")
    p.add_argument("--upscale", type=int, default=4, help="nearest-neighbour upscale of the video frames")
    p.add_argument("--out", type=Path, default=None,
                   help="with --video: the mp4 (a path ending in .mp4) or its folder (default: the run's videos/)")
    p.add_argument("--seed-offset", type=int, default=200000, help="env seed = run seed + this")
    a = p.parse_args(argv)
    for flag, value, lo in (("--episodes", a.episodes, 1), ("--upscale", a.upscale, 1), ("--seed-offset", a.seed_offset, 0)):
        if value < lo:
            print(f"error: {flag}={value} is invalid; allowed: an integer >= {lo}", file=sys.stderr)
            raise SystemExit(2)

    from s2r_lightning import build, rundir
    from s2r_lightning.errors import ConfigError, ResourceError, check_writable_dir, os_error

    def fail(err: Exception) -> None:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(1 if isinstance(err, ResourceError) else 2) from None

    if not rundir.loadable(a.ckpt):
        print(f"error: not a checkpoint: {a.ckpt}; allowed: a checkpoint written by s2r-lightning", file=sys.stderr)
        raise SystemExit(2)
    if a.out is not None and not a.video:
        print("error: --out is the video's place and there is no --video; allowed: --video with --out, "
              "or neither", file=sys.stderr)
        raise SystemExit(2)
    if a.video:  # before the episodes: an unwritable place is said at once, not after them
        folder, named, video_flag = video_place(a.out, a.ckpt)
        if named is not None and named.is_dir():
            fail(ConfigError(f"{video_flag} is a directory; allowed: a file path ending in .mp4, or a folder"))
        if named is not None and named.exists():  # a path the user named: the default names are never taken
            fail(ConfigError(f"{video_flag} exists; allowed: another path (an evaluation replaces no file)"))
        try:
            check_writable_dir(video_flag, folder)
        except ConfigError as err:
            fail(err)
    try:
        module = build.load_module(a.ckpt)
    except ConfigError as err:  # an export, or a checkpoint of another version
        fail(err)
    module.eval()
    cfg = evaluation_config(module.run_config, a.setting)
    seed = int(cfg.seed) + a.seed_offset
    if seed >= 2**32:
        print(f"error: --seed-offset={a.seed_offset} is invalid with the run's seed {int(cfg.seed)}; "
              f"allowed: at most {2**32 - 1 - int(cfg.seed)} (run seed + offset below 2**32)", file=sys.stderr)
        raise SystemExit(2)
    try:
        build.verify_backgrounds(cfg, splits=("eval",))  # the only split it plays on
        env = build.make_env(cfg, seed=seed, split="eval")
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    same = build.eval_on_train_backgrounds(cfg)
    if same:
        print(f"note: {same}", flush=True)
    video = (named or free_video_name(folder, a.ckpt, str(cfg.setting.name))) if a.video else None
    returns, frames = run_episodes(module, env, a.episodes, record=video is not None)
    mean, std = float(np.mean(returns)), float(np.std(returns))
    if video is not None:
        from s2r_lightning.callbacks.evaluation import write_mp4

        big = [np.kron(f, np.ones((a.upscale, a.upscale, 1), dtype=np.uint8)) for f in frames]
        try:
            write_mp4(video, big, fps=30)
        except OSError as err:  # a full disk, or the folder changed since the check
            fail(os_error(video_flag, err))
    counters = module.counters.state_dict()
    print(f"{cfg.task.name} / {cfg.agent.name} / trained on {module.run_config['setting']['name']}, evaluated on "
          f"{cfg.setting.name}: {mean:.1f} +- {std:.1f} over {a.episodes} episodes "
          f"(checkpoint at env step {counters['env_steps'] * counters.get('world_size', 1)})")
    result = {
        "episode_return_mean": mean, "episode_return_std": std, "episodes": a.episodes,
        "returns": returns, "task": str(cfg.task.name), "agent": str(cfg.agent.name),
        "trained_setting": module.run_config["setting"]["name"], "setting": str(cfg.setting.name),
        "env_step": counters["env_steps"] * counters.get("world_size", 1), "seed": seed,
        "checkpoint": str(a.ckpt), "video": str(video) if video else None,
        # False: a source_dir without an eval_source_dir, so these are the training backgrounds
        "held_out_backgrounds": cfg.setting.background is not None and same is None,
    }  # fmt: skip
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
