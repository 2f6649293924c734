"""make_env: shapes, frame stack, action repeat, seeding, truncation, render cadence, state_dict."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

from s2r_lightning.envs import (
    DEFAULT_ACTION_REPEAT,
    TASKS,
    BackgroundSpec,
    default_action_repeat,
    default_camera_id,
    make_env,
    rendering,
    resolve_task,
)

SIZE = 32  # small frames: llvmpipe's cost is per frame, the pixel count barely matters


def _actions(env, n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, env.action_shape) for _ in range(n)]


def test_resolve_task_short_names_and_any_suite_task() -> None:
    assert resolve_task("cup_catch") == ("ball_in_cup", "catch")
    assert resolve_task("walker_run") == ("walker", "run")
    assert resolve_task("ball_in_cup_catch") == ("ball_in_cup", "catch")
    assert resolve_task("point_mass_easy") == ("point_mass", "easy")
    assert resolve_task("hopper-stand") == ("hopper", "stand")
    with pytest.raises(ValueError, match=r"`task`.*cartpole_swingup.*dm_control\.suite") as err:
        resolve_task("cartpole_fly")
    assert "\n" not in str(err.value)


def test_defaults_per_domain() -> None:
    assert [default_action_repeat(TASKS[t][0]) for t in ("cartpole_swingup", "finger_spin")] == [
        8,
        2,
    ]
    assert DEFAULT_ACTION_REPEAT["ball_in_cup"] == 4
    assert default_action_repeat("hopper") == 4
    assert default_camera_id("quadruped") == 2 and default_camera_id("walker") == 0
    env = make_env("quadruped_walk", seed=0, from_pixels=False)  # no quadruped render: slow
    assert env.camera_id == 2


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"image_size": 0}, "image_size"),
        ({"frame_stack": 0}, "frame_stack"),
        ({"action_repeat": 0}, "action_repeat"),
        ({"episode_length": 4}, "episode_length"),  # shorter than one policy step (repeat 8)
        ({"seed": -1}, "seed"),
        ({"camera_id": 7}, "camera_id"),
        ({"image_size": 500}, r"image_size=500 .*framebuffer is 640x480; allowed: an integer in 16\.\.480"),
    ],
)
def test_bad_arguments_name_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValueError, match=field):
        make_env("cartpole_swingup", **{"seed": 0, **kwargs})


def test_an_unbounded_action_spec_is_refused_and_a_bounded_one_mapped() -> None:
    with pytest.raises(ValueError, match=r"^task\.name='lqr_lqr_6_2' is invalid: its actuators are unbounded"):
        make_env("lqr_lqr_6_2", seed=0, from_pixels=False)
    # quadruped's bounds differ per actuator: -1 and 1 land on each one's own limits
    env = make_env("quadruped_walk", seed=0, from_pixels=False)
    spec = env._env.action_spec()
    np.testing.assert_allclose(env._actions(-np.ones(spec.shape)), spec.minimum)
    np.testing.assert_allclose(env._actions(np.ones(spec.shape)), spec.maximum)


def test_pixel_shapes_channels_first_and_frame_stack() -> None:
    env = make_env("cartpole_swingup", seed=0, image_size=SIZE, frame_stack=3)
    assert env.observation_shape == (9, SIZE, SIZE) and env.frame_shape == (3, SIZE, SIZE)
    assert env.action_shape == (1,) and env.action_repeat == 8
    first = env.reset()
    assert first.first and first.reward == 0.0 and not first.last
    assert first.obs.shape == (9, SIZE, SIZE) and first.obs.dtype == np.uint8
    # Reset repeats the first frame; it is channels-first: the current view, transposed.
    frame = env.render_frame().transpose(2, 0, 1)
    for k in range(3):
        np.testing.assert_array_equal(first.obs[3 * k : 3 * k + 3], frame)
    previous = first.obs
    for action in _actions(env, 2):
        step = env.step(action)
        np.testing.assert_array_equal(step.obs[:6], previous[3:])  # shift by one frame
        np.testing.assert_array_equal(step.obs[6:], env.render_frame().transpose(2, 0, 1))
        assert not np.array_equal(step.obs[6:], previous[6:])  # newest frame last
        previous = step.obs
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))


def test_state_observations() -> None:
    env = make_env("cartpole_swingup", seed=0, from_pixels=False, frame_stack=3)
    step = env.reset()
    assert env.frame_stack == 1 and env.observation_shape == (5,) == env.frame_shape
    assert step.obs.dtype == np.float32 and step.obs.shape == (5,)


def test_reward_is_sum_over_action_repeat_like_raw_dm_control() -> None:
    env = make_env("cartpole_swingup", seed=3, from_pixels=False)
    from dm_control import suite  # imported after make_env chose the GL backend

    raw = suite.load("cartpole", "swingup", task_kwargs={"random": 3})
    raw_first = raw.reset()
    first = env.reset()

    def flat(observation) -> np.ndarray:
        return np.concatenate([v.ravel() for v in observation.values()]).astype(np.float32)

    np.testing.assert_array_equal(first.obs, flat(raw_first.observation))
    for action in _actions(env, 4):
        timesteps = [raw.step(action) for _ in range(8)]
        step = env.step(action)
        assert step.reward == sum(float(t.reward) for t in timesteps)
        np.testing.assert_array_equal(step.obs, flat(timesteps[-1].observation))


def test_seeding() -> None:
    def rollout(seed: int) -> tuple[np.ndarray, list[float]]:
        env = make_env("cheetah_run", seed=seed, image_size=SIZE)
        first = env.reset().obs
        return first, [env.step(a).reward for a in _actions(env, 3)]

    obs_a, rewards_a = rollout(1)
    obs_b, rewards_b = rollout(1)
    obs_c, rewards_c = rollout(2)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert rewards_a == rewards_b
    assert not np.array_equal(obs_a, obs_c) and rewards_a != rewards_c


def test_truncation_exactly_at_episode_end() -> None:
    env = make_env("cartpole_swingup", seed=0, from_pixels=False, episode_length=24)
    assert env.max_policy_steps == 3  # 24 env steps / action repeat 8
    for _ in range(2):  # two episodes: the counter restarts at reset
        env.reset()
        flags = [(s.truncated, s.terminated) for s in (env.step(np.zeros(1)) for _ in range(3))]
        assert flags == [(False, False), (False, False), (True, False)]
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(1))


@pytest.mark.parametrize("background", [None, BackgroundSpec("image")])
def test_render_once_per_policy_step(monkeypatch, background) -> None:
    env = make_env("cartpole_swingup", seed=0, image_size=SIZE, background=background)
    from dm_control.mujoco.engine import Camera

    calls = {"rgb": 0, "segmentation": 0, "physics": 0}
    render, physics_step = Camera.render, env.physics.step

    def counting_render(self, *args, segmentation: bool = False, **kwargs):
        calls["segmentation" if segmentation else "rgb"] += 1
        return render(self, *args, segmentation=segmentation, **kwargs)

    def counting_step(*args, **kwargs):
        calls["physics"] += 1
        return physics_step(*args, **kwargs)

    monkeypatch.setattr(Camera, "render", counting_render)
    monkeypatch.setattr(env.physics, "step", counting_step)
    env.reset()
    for action in _actions(env, 3):
        env.step(action)
    segmentations = 0 if background is None else 4
    assert calls == {"rgb": 4, "segmentation": segmentations, "physics": 3 * 8}


@pytest.mark.parametrize(
    ("task", "kwargs", "steps"),
    [
        ("cartpole_swingup", {"background": BackgroundSpec("video")}, 3),
        # reacher's target is a model field, moved per episode; image background.
        ("reacher_easy", {"background": BackgroundSpec("image")}, 3),
        # walker on the ground: contacts, so the solver's warm start is part of the state.
        ("walker_walk", {"from_pixels": False}, 30),
    ],
)
def test_state_dict_round_trip_mid_episode(task: str, kwargs: dict, steps: int) -> None:
    kwargs = {"seed": 5, "image_size": SIZE, "episode_length": 400, **kwargs}
    env = make_env(task, **kwargs)
    env.reset()
    env.step(np.zeros(env.action_shape))
    env.reset()  # second episode: a new initial state, target and background
    for action in _actions(env, steps, seed=1):
        env.step(action)
    state = env.state_dict()
    actions = _actions(env, 6, seed=2)
    expected = [env.step(a) for a in actions]

    fresh = make_env(task, **kwargs)
    fresh.load_state_dict(state)
    for action, want in zip(actions, expected, strict=True):
        got = fresh.step(action)
        np.testing.assert_array_equal(got.obs, want.obs)
        assert (got.reward, got.truncated, got.terminated) == (
            want.reward,
            want.truncated,
            want.terminated,
        )
    with pytest.raises(ValueError, match="state_dict"):
        make_env(task, **{**kwargs, "episode_length": 200}).load_state_dict(state)


def test_extra_suite_task_by_name() -> None:
    env = make_env("point_mass_easy", seed=0, image_size=SIZE)
    assert env.action_repeat == 4 and env.action_shape == (2,)
    env.reset()
    step = env.step(np.ones(2))
    assert step.obs.shape == (9, SIZE, SIZE) and not step.last


def test_gl_backend_probes_an_explicit_setting_once(monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.delenv(rendering._CHECKED, raising=False)
    tried = []
    monkeypatch.setattr(rendering, "_probe", lambda backend: tried.append(backend))
    assert rendering.ensure_gl_backend() == "osmesa"
    assert rendering.ensure_gl_backend() == "osmesa"  # checked once per process tree
    assert tried == ["osmesa"] and rendering.os.environ[rendering._CHECKED] == "osmesa"


@pytest.mark.parametrize("value", ["glfw", "nonsense"])
def test_an_explicit_backend_that_cannot_render_is_refused_in_one_line(monkeypatch, value: str) -> None:
    monkeypatch.setenv("MUJOCO_GL", value)
    monkeypatch.delenv(rendering._CHECKED, raising=False)
    with pytest.raises(rendering.GLBackendError, match=f"MUJOCO_GL='{value}' cannot render here .*allowed: egl, osmesa") as err:
        rendering.ensure_gl_backend()  # the real probe: neither renders headless here
    assert "\n" not in str(err.value)


def test_gl_backend_falls_back_and_caches_choice(monkeypatch) -> None:
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
    monkeypatch.delenv(rendering._CHECKED, raising=False)
    monkeypatch.delitem(sys.modules, "dm_control._render", raising=False)
    tried = []

    def probe(backend: str) -> str | None:
        tried.append(backend)
        return "eglInitialize failed" if backend == "egl" else None

    monkeypatch.setattr(rendering, "_probe", probe)
    assert rendering.ensure_gl_backend() == "osmesa"
    assert tried == ["egl", "osmesa"]
    assert (
        rendering.os.environ["MUJOCO_GL"] == "osmesa" == rendering.os.environ["PYOPENGL_PLATFORM"]
    )
    # cached for this process and its children: a second call (a worker, an eval) probes nothing
    assert rendering.ensure_gl_backend() == "osmesa" and tried == ["egl", "osmesa"]
    assert rendering.os.environ[rendering._CHECKED] == "osmesa"


def test_gl_backend_errors(monkeypatch) -> None:
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(rendering, "_probe", lambda backend: "libEGL.so not found")
    with pytest.raises(RuntimeError, match="egl: libEGL.*osmesa: libEGL.*MUJOCO_GL") as err:
        rendering.ensure_gl_backend()
    assert "\n" not in str(err.value)
    # dm_control imported first, with an auto-picked backend: say so instead of failing later.
    monkeypatch.setattr(rendering, "_probe", lambda backend: None)
    monkeypatch.setitem(sys.modules, "dm_control._render", types.SimpleNamespace(BACKEND="glfw"))
    with pytest.raises(RuntimeError, match="before importing dm_control"):
        rendering.ensure_gl_backend()
