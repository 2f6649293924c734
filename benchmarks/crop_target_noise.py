"""How much of S2R's next-latent target is crop noise, measured on a checkpoint.

S2R predicts the target encoder's features of the next observation, rho_bar(crop(s')), from the
latent of crop(s) and the action. With `agent.share_next_crop=false` (RAD's convention) s' gets a
crop offset of its own, independent of s's, so the target moves with an offset the predictor
cannot know: that part of the target's variance is noise no predictor can explain. With
`share_next_crop=true` s' is cropped at s's offset, which the predictor sees in crop(s).

For a batch of transitions from the checkpoint's replay, with its target encoder:

- `target_var`: the batch variance of rho_bar(crop(s')) per feature, averaged over features
  (what training logs as train/s2r/target_var);
- `crop_noise_var`: the variance of rho_bar(crop(s')) over crops of the same s', averaged over
  samples and features (half the mean squared difference of two independent crops);
- `noise_fraction` = crop_noise_var / target_var: the share of the independent-crop target that is
  crop noise (an upper bound on how much of its variance a predictor can explain is 1 minus it);
- `step_var`: half the mean squared change from rho_bar(crop_o(s)) to rho_bar(crop_o(s')) at one
  offset o: how far one transition moves the features, the dynamics signal to predict.

Works for any pixel agent's checkpoint (the encoder is the critic target's); the replay comes
from the checkpoint, or from the run's replay folder when it was a memmap.

    python benchmarks/crop_target_noise.py RUN_DIR/checkpoints/last.ckpt [--batch 512 --repeats 8]

Prints one JSON object as its last line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import torch


def measure(encoder: torch.nn.Module, obs: torch.Tensor, next_obs: torch.Tensor, *, kind: str, size: int,
            pad: int, generator: torch.Generator, paste: int | None = None) -> dict[str, float]:
    """The figures above for one batch: obs, next_obs uint8 (B, C, H, W)."""
    from s2r_lightning.data.augment import make_views

    with torch.no_grad():  # a measurement: no graph
        views, shared = make_views(obs, next_obs, n_views=1, kind=kind, size=size, pad=pad, share_next=True,
                                   paste=paste, generator=generator)
        _, independent = make_views(obs, next_obs, n_views=2, kind=kind, size=size, pad=pad, share_next=False,
                                    paste=paste, generator=generator)
        f_s, f_shared = encoder(views[0]).float(), encoder(shared[0]).float()
        f_a, f_b = encoder(independent[0]).float(), encoder(independent[1]).float()
    target_var = float(f_a.var(0).mean())
    noise = float((f_a - f_b).square().mean() / 2)
    return {"target_var": target_var, "crop_noise_var": noise,
            "noise_fraction": noise / target_var if target_var > 0 else float("nan"),
            "step_var": float((f_shared - f_s).square().mean() / 2)}


def load_replay(ckpt_path: Path, ckpt: dict[str, Any]) -> Any:
    """The checkpoint's replay buffer (rank 0's), rebuilt and filled."""
    from s2r_lightning.data.replay import FrameReplayBuffer

    cfg = ckpt["run_config"]
    state = next((v["buffer"] for v in ckpt.values() if isinstance(v, dict) and "buffer" in v and "collector" in v), None)
    if state is None:
        raise ValueError(f"{ckpt_path}: no replay state in this checkpoint")
    c = state["config"]
    kw: dict[str, Any] = dict(capacity=c["capacity"], frame_shape=tuple(c["frame_shape"]), action_dim=c["action_dim"],
                              frame_stack=int(cfg["env"]["frame_stack"]), n_step=int(cfg["replay"]["n_step"]),
                              discount=float(cfg["agent"]["discount"]), frame_dtype=c["frame_dtype"])
    if state["storage"]:
        buf = FrameReplayBuffer(storage="ram", **kw)
    else:  # a memmap run: the frames stay in its replay folder
        folder = ckpt_path.resolve().parent.parent / "replay" / "rank_0"
        if not folder.is_dir():
            raise ValueError(f"{ckpt_path}: its replay was a memmap and {folder} is gone")
        buf = FrameReplayBuffer(storage="memmap", directory=folder, **kw)
    buf.load_state_dict(state)
    return buf


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("ckpt", type=Path, help="a checkpoint of a pixel agent (run_dir/checkpoints/last.ckpt)")
    p.add_argument("--batch", type=int, default=512, help="transitions per batch (default 512)")
    p.add_argument("--repeats", type=int, default=8, help="batches averaged (default 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the crops (the replay sampler continues "
                   "from the checkpoint's state, so one checkpoint always gives the same transitions)")
    p.add_argument("--quick", action="store_true", help="one batch of 64")
    a = p.parse_args(argv)
    if a.quick:
        a.batch, a.repeats = 64, 1
    if a.batch < 2 or a.repeats < 1:
        p.error("--batch must be >= 2 and --repeats >= 1")

    from s2r_lightning import build, rundir

    if not rundir.loadable(a.ckpt):
        print(f"error: not a checkpoint: {a.ckpt}; allowed: a checkpoint written by s2r-lightning", file=sys.stderr)
        raise SystemExit(2)
    module = build.load_module(a.ckpt)
    module.eval()
    if not module.pixels:
        print(f"error: {a.ckpt} is a state agent's checkpoint; allowed: a pixel agent's", file=sys.stderr)
        raise SystemExit(2)
    ckpt = torch.load(a.ckpt, map_location="cpu", weights_only=False, mmap=True)
    try:
        buf = load_replay(a.ckpt, ckpt)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    gen = torch.Generator().manual_seed(a.seed)
    hp = module.hp
    rows = []
    for _ in range(a.repeats):
        batch = buf.sample(a.batch)
        rows.append(measure(module.critic_target.encoder, batch.obs, batch.next_obs, kind=hp.augment,
                            size=hp.crop_size, pad=hp.shift_pad, paste=hp.translate_size, generator=gen))
    figures = {k: sum(r[k] for r in rows) / len(rows) for k in rows[0]}
    counters = module.counters.state_dict()
    result = {"checkpoint": str(a.ckpt), "agent": str(module.run_config["agent"]["name"]),
              "task": str(module.run_config["task"]["name"]), "augment": hp.augment,
              "share_next_crop": bool(hp.share_next_crop),
              "env_step": counters["env_steps"] * counters.get("world_size", 1),
              "batch": a.batch, "repeats": a.repeats, **figures}
    print(f"{result['task']} / {result['agent']} at env step {result['env_step']}: crop noise is "
          f"{figures['noise_fraction']:.0%} of the independent-crop target's variance "
          f"(target var {figures['target_var']:.4f}, crop noise {figures['crop_noise_var']:.4f}, "
          f"one transition's change {figures['step_var']:.4f})")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
