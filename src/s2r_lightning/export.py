"""Export a trained agent for acting: the networks it acts with, its config and specs, no replay.

    python -m s2r_lightning.export CKPT --out policy.pt [--with-critic] [--force]
    make export CKPT=run_dir/checkpoints/last.ckpt OUT=policy.pt

Load it with `s2r_lightning.load_policy(path)` (s2r_lightning/policy.py). A training checkpoint
carries the whole replay buffer (about 3 GB at the paper's settings); an export is megabytes.
The last line printed is one JSON object (path, size, what it holds).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from s2r_lightning.errors import OneLineParser


def main(argv: list[str] | None = None) -> dict[str, object]:
    p = OneLineParser(prog="python -m s2r_lightning.export", description=__doc__.splitlines()[0])
    p.add_argument("ckpt", type=Path, help="a checkpoint written by s2r-lightning (run_dir/checkpoints/last.ckpt)")
    p.add_argument("--out", type=Path, required=True, help="the export file to write (e.g. policy.pt)")
    p.add_argument("--with-critic", action="store_true", help="keep the critic too (Q-values, fine-tuning)")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    a = p.parse_args(argv)

    import torch

    from s2r_lightning import build, rundir
    from s2r_lightning.errors import ConfigError, ResourceError, check_writable_dir, os_error
    from s2r_lightning.policy import export_dict

    def fail(msg: str) -> None:
        print(f"error: {msg}", file=sys.stderr)
        raise SystemExit(2)

    if not rundir.loadable(a.ckpt):
        fail(f"CKPT={str(a.ckpt)!r} is not a checkpoint of s2r-lightning; allowed: e.g. run_dir/checkpoints/last.ckpt")
    if a.out.exists() and not a.force:
        fail(f"--out={str(a.out)!r} exists; allowed: another path, or --force to replace it")
    if a.out.exists() and a.out.is_dir():
        fail(f"--out={str(a.out)!r} is a directory; allowed: a file path")
    if not a.out.parent.is_dir():
        fail(f"--out={str(a.out)!r}: the folder {str(a.out.parent)!r} does not exist")
    try:
        check_writable_dir(f"--out={str(a.out)!r}", a.out.parent)  # read-only, no permission
    except ConfigError as err:
        fail(str(err))
    try:
        module = build.load_module(a.ckpt)
    except ConfigError as err:  # an export already, or a checkpoint of another version
        fail(str(err))
    data = export_dict(module, with_critic=a.with_critic)
    tmp = a.out.with_name(a.out.name + ".tmp")
    try:
        torch.save(data, tmp)
        tmp.replace(a.out)  # a kill leaves the old file or the whole new one
    except OSError as err:
        tmp.unlink(missing_ok=True)
        reason = os_error(f"--out={str(a.out)!r}", err)
        print(f"error: {reason}", file=sys.stderr)
        raise SystemExit(1 if isinstance(reason, ResourceError) else 2) from None
    except RuntimeError as err:  # torch's own file writer: a file it cannot open or a failed write
        tmp.unlink(missing_ok=True)
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        fail(f"--out={str(a.out)!r} cannot be written ({first}); allowed: a writable path with free space")
    size = a.out.stat().st_size
    counters = data["counters"]
    env_step = int(counters["env_steps"]) * int(counters.get("world_size", 1))
    cfg = data["run_config"]
    print(f"exported {cfg['agent']['name']} on {cfg['task']['name']} at env step {env_step} to {a.out} "
          f"({size / 2**20:.1f} MiB{', with the critic' if a.with_critic else ''})")
    result = {"out": str(a.out), "bytes": size, "with_critic": a.with_critic, "env_step": env_step,
              "agent": cfg["agent"]["name"], "task": cfg["task"]["name"], "checkpoint": str(a.ckpt)}
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
