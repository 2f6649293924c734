"""make_gym: gymnasium's own checker, truncation at the time limit, seeding, rendering, bad input."""

from __future__ import annotations

import subprocess
import sys
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from s2r_lightning.envs import make_gym  # noqa: E402

SIZE = 32
EPISODE = 80  # env steps: 10 policy steps of cartpole_swingup (action repeat 8)
TASK = "cartpole_swingup"


@contextmanager
def gym_env(**kwargs: Any) -> Iterator[Any]:
    env = make_gym(kwargs.pop("task", TASK), **{"seed": 0, "image_size": SIZE, "episode_length": EPISODE, **kwargs})
    try:
        yield env
    finally:
        env.close()


# What check_env says of every env that is not registered (no spec to re-make it from), and of a
# state space, which is unbounded by nature. Anything else it says is a failure.
EXPECTED_WARNINGS = ("not having a spec", "minimum value is -infinity", "maximum value is infinity")


@pytest.mark.parametrize("from_pixels", [True, False], ids=["pixels", "state"])
def test_gymnasium_check_env_passes(from_pixels: bool) -> None:
    with gym_env(from_pixels=from_pixels) as env, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    unexpected = [str(w.message) for w in caught if not any(e in str(w.message) for e in EXPECTED_WARNINGS)]
    assert not unexpected


def test_spaces_match_the_project_env() -> None:
    with gym_env() as pixels, gym_env(from_pixels=False) as state:
        assert pixels.observation_space == gymnasium.spaces.Box(0, 255, (9, SIZE, SIZE), np.uint8)
        assert state.observation_space == gymnasium.spaces.Box(-np.inf, np.inf, (5,), np.float32)
        for env in (pixels, state):
            assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (1,), np.float32)
        assert pixels.metadata["render_modes"] == ["rgb_array"]
        assert pixels.metadata["render_fps"] == pytest.approx(1 / (0.01 * 8))  # cartpole: 10 ms x 8


def test_a_rollout_is_truncated_at_the_time_limit_and_never_terminated() -> None:
    with gym_env(from_pixels=False) as env:
        env.action_space.seed(0)
        for _ in range(2):  # the second episode too: reset after truncation starts afresh
            obs, info = env.reset()
            flags = []
            for _ in range(EPISODE // 8):
                obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
                assert obs in env.observation_space and isinstance(reward, float)
                flags.append((terminated, truncated))
            assert flags == [(False, False)] * (EPISODE // 8 - 1) + [(False, True)]


def test_the_same_seed_gives_the_same_first_observation() -> None:
    with gym_env(seed=3) as a, gym_env(seed=3) as b, gym_env(seed=9) as other:
        first, _ = a.reset()
        assert np.array_equal(first, b.reset()[0])
        other.reset()
        other.step(other.action_space.sample())
        assert np.array_equal(first, other.reset(seed=3)[0])  # a seeded reset restarts the stream
    with gym_env(seed=3, from_pixels=False) as a, gym_env(seed=4, from_pixels=False) as b:
        assert not np.array_equal(a.reset()[0], b.reset()[0])  # another seed, another start


def test_render_is_the_current_view_background_included() -> None:
    with gym_env(setting="image") as env, gym_env() as plain:
        obs, _ = env.reset()
        obs, *_ = env.step(env.action_space.sample())
        frame = env.render()
        assert frame.shape == (SIZE, SIZE, 3) and frame.dtype == np.uint8
        assert np.array_equal(frame, obs[-3:].transpose(1, 2, 0))  # the newest stacked frame
        assert not np.array_equal(plain.reset()[0], env.reset(seed=0)[0])  # the photograph is there
    with gym_env(render_mode=None) as env:
        env.reset()
        assert env.render() is None


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"task": "cartpole_swingupp"}, "`task`"),
        ({"setting": "noise"}, "setting='noise' is invalid; allowed: default, image, video"),
        ({"setting": "image", "split": "test"}, "split='test' is invalid"),
        ({"source_dir": "/tmp"}, "source_dir='/tmp' needs a background"),
        ({"render_mode": "human"}, "render_mode='human' is invalid"),
        ({"image_size": 0}, "image_size must be an integer >= 1"),
        ({"seed": 2**32}, "seed must be < 2**32"),
    ],
)
def test_bad_arguments_are_one_line_naming_the_field(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError) as err:
        make_gym(kwargs.pop("task", TASK), **{"image_size": SIZE, **kwargs})
    assert field in str(err.value) and "\n" not in str(err.value)


def test_importing_the_envs_package_does_not_import_gymnasium() -> None:
    code = "import sys, s2r_lightning.envs; assert 'gymnasium' not in sys.modules"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120).returncode == 0
