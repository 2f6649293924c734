"""Environment speed: policy steps per second for the default / image / video settings.

Each figure sits next to a raw `physics.render(size, size, camera_id=0)` measured in the same
run, interleaved round by round (the CPU is shared, so absolute numbers drift; ratios less).
ratio = wrapper ms per policy step / raw render ms. Goals: image <= 1.25, video <= 1.5.

    python benchmarks/env_speed.py [--quick]

The last line printed is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import numpy as np

from s2r_lightning.envs import BackgroundSpec, DMCEnv, make_env, resolve_task

TASKS = ("cartpole_swingup", "cheetah_run", "walker_walk")
SETTINGS: dict[str, BackgroundSpec | None] = {
    "default": None,
    "image": BackgroundSpec("image"),
    "video": BackgroundSpec("video"),
}
GOALS = {"image": 1.25, "video": 1.5}


def _ms_per_call(fn: Callable[[], object], n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n * 1e3


def _stepper(env: DMCEnv, rng: np.random.Generator) -> Callable[[], object]:
    """One policy step with a random action; a reset at episode end is not timed."""
    state = {"last": False}

    def step() -> object:
        if state["last"]:
            # Resets are rare (one per 125-500 policy steps) and timed separately.
            env.reset()
        result = env.step(rng.uniform(-1, 1, env.action_shape))
        state["last"] = result.last
        return result

    return step


def bench_task(task: str, size: int, rounds: int, n: int) -> dict[str, object]:
    """Interleaved rounds of raw renders and of n policy steps per setting; medians."""
    envs = {name: make_env(task, seed=0, image_size=size, background=spec)
            for name, spec in SETTINGS.items()}  # fmt: skip
    from dm_control import suite  # after make_env chose the GL backend

    raw = suite.load(*resolve_task(task), task_kwargs={"random": 0})
    raw.reset()
    reset_ms = {}
    for name, env in envs.items():
        env.reset()  # the first reset also creates the GL context: warm up first
        for _ in range(3):
            env.step(np.zeros(env.action_shape))
        reset_ms[name] = _ms_per_call(env.reset, 1)  # a video reset builds its clip
    for _ in range(3):
        raw.physics.render(size, size, camera_id=0)

    rng = np.random.default_rng(0)
    steppers = {name: _stepper(env, rng) for name, env in envs.items()}
    raw_ms: list[float] = []
    step_ms: dict[str, list[float]] = {name: [] for name in envs}
    frame_ms: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(rounds):
        raw_ms.append(_ms_per_call(lambda: raw.physics.render(size, size, camera_id=0), n))
        for name, env in envs.items():
            step_ms[name].append(_ms_per_call(steppers[name], n))
            frame_ms[name].append(_ms_per_call(env.render_frame, max(n // 4, 1)))
    raw_render = statistics.median(raw_ms)
    result: dict[str, object] = {"raw_render_ms": raw_render}
    for name in envs:
        per_step = statistics.median(step_ms[name])
        result[name] = {
            "steps_per_s": 1e3 / per_step,
            "ms_per_step": per_step,
            "render_ms": statistics.median(frame_ms[name]),
            "reset_ms": reset_ms[name],
            "ratio": per_step / raw_render,
        }
    for env in envs.values():
        env.close()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions, same sizes")
    parser.add_argument("--size", type=int, default=100, help="frame size (paper: 100)")
    args = parser.parse_args()
    rounds, n = (3, 8) if args.quick else (5, 40)

    per_task = {task: bench_task(task, args.size, rounds, n) for task in TASKS}
    print(f"{'task':18s} {'setting':8s} {'steps/s':>8s} {'ms/step':>8s} {'render':>7s} "
          f"{'raw':>6s} {'ratio':>6s} {'reset':>7s}")  # fmt: skip
    for task, result in per_task.items():
        for name in SETTINGS:
            r = result[name]
            print(f"{task:18s} {name:8s} {r['steps_per_s']:8.1f} {r['ms_per_step']:8.2f} "
                  f"{r['render_ms']:7.2f} {result['raw_render_ms']:6.2f} {r['ratio']:6.2f} "
                  f"{r['reset_ms']:7.1f}")  # fmt: skip
    summary: dict[str, object] = {
        "image_size": args.size,
        "quick": args.quick,
        "raw_render_ms": statistics.mean(r["raw_render_ms"] for r in per_task.values()),
        "per_task": per_task,
        "goals": GOALS,
    }
    for name in SETTINGS:
        summary[f"ratio_{name}"] = statistics.mean(r[name]["ratio"] for r in per_task.values())
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
