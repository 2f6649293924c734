"""The project's DMControl environment behind the gymnasium API (`pip install 's2r-lightning[gym]'`).

    env = make_gym("cup_catch", setting="video", seed=1)
    obs, info = env.reset()                    # uint8 (9, 100, 100): 3 stacked RGB frames
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

The env is the one training uses (`make_env`: action repeat, frame stack, exact distractor
backgrounds), so a seed gives the same episodes here as in a run with that seed. DMControl tasks
have no terminal states: an episode ends by truncation at `episode_length` env steps;
`terminated` is True only where a task ends itself (discount 0).
"""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as err:  # the optional extra
    raise ImportError("s2r_lightning.envs.make_gym needs gymnasium: pip install 's2r-lightning[gym]'") from err

from .backgrounds import BackgroundSpec
from .dmc import DMCEnv, make_env

SETTINGS = ("default", "image", "video")
RENDER_MODES = ("rgb_array",)


class DMCGymEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """A DMCEnv as a gymnasium.Env; build it with make_gym().

    observation_space: Box(0, 255, (3 * frame_stack, H, W), uint8), newest frame last, for pixels;
                       Box(-inf, inf, (D,), float32), the proprioceptive state, otherwise.
    action_space:      Box(-1, 1, (A,), float32), mapped onto the task's action bounds.
    reset(seed=s):     restarts the task's and the background's random streams from s, exactly
                       as make_env(seed=s) does; reset() without a seed continues them.
    render():          the current view, (H, W, 3) uint8, background included (H = image_size).
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": None}

    def __init__(self, env: DMCEnv, *, render_mode: str | None = "rgb_array") -> None:
        _check_render_mode(render_mode)
        self.env = env
        self.render_mode = render_mode
        # per instance: the frame rate is one frame per policy step of this task and action repeat
        self.metadata = {"render_modes": list(RENDER_MODES), "render_fps": 1.0 / env.policy_step_s}
        if len(env.observation_shape) == 3:
            self.observation_space = spaces.Box(0, 255, env.observation_shape, np.uint8)
        else:
            self.observation_space = spaces.Box(-np.inf, np.inf, env.observation_shape, np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, env.action_shape, np.float32)
        self._closed = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; (observation, info). `options` is accepted and unused."""
        super().reset(seed=seed)
        if seed is not None:
            self.env.reseed(seed)
        return self.env.reset().obs, {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One policy step (action_repeat env steps): (obs, reward summed over them, terminated,
        truncated, info). truncated is True at the time limit."""
        step = self.env.step(np.asarray(action, dtype=np.float32))
        # Python bools: gymnasium's checker compares with `is False`
        return step.obs, float(step.reward), bool(step.terminated), bool(step.truncated), {}

    def render(self) -> np.ndarray | None:
        """(image_size, image_size, 3) uint8 with render_mode='rgb_array'; None without one."""
        if self.render_mode is None:
            return None
        return self.env.render_frame()

    def close(self) -> None:
        """Free the renderer and the GL context; a second call does nothing."""
        if not self._closed:
            self._closed = True
            self.env.close()


def _check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode={render_mode!r} is invalid; allowed: rgb_array or None")


def _random_seed() -> int:
    """A seed in [0, 2**32) from the OS's entropy (gymnasium's meaning of seed=None)."""
    return int(np.random.SeedSequence().generate_state(1)[0])


def make_gym(
    task: str,
    setting: str = "default",
    seed: int | None = None,
    *,
    from_pixels: bool = True,
    image_size: int = 100,
    frame_stack: int = 3,
    action_repeat: int | None = None,
    camera_id: int | None = None,
    episode_length: int = 1000,
    source_dir: str | None = None,
    split: str = "train",
    render_mode: str | None = "rgb_array",
) -> DMCGymEnv:
    """The gymnasium env of `task` (a short name of TASKS or any dm_control `domain_task`).

    setting:        default | image | video (distractor backgrounds, as `setting=` of a run).
    seed:           seeds the task and the background (None: a random seed); reset(seed=) reseeds.
    source_dir:     image / video backgrounds from this directory (None: the built-in sources).
    split:          built-in sources only: "train" (what training sees) or "eval" (the disjoint
                    evaluation photographs).
    The other options are make_env's and the config's `env.*` keys: image_size (pixels, before
    any crop), frame_stack, action_repeat and camera_id (None: the domain's default), and
    episode_length in env steps.

    Raises:
        ValueError: one line naming the bad argument (task, setting, split, sizes, seed, ...).
    """
    if setting not in SETTINGS:
        raise ValueError(f"setting={setting!r} is invalid; allowed: {', '.join(SETTINGS)}")
    if split not in ("train", "eval"):
        raise ValueError(f"split={split!r} is invalid; allowed: train, eval")
    if setting == "default" and source_dir is not None:
        raise ValueError(f"source_dir={source_dir!r} needs a background; allowed: setting='image' or 'video' with it")
    _check_render_mode(render_mode)
    background = None
    if setting != "default":
        # As a run does: a user directory is used whole, the built-in sources by split.
        background = BackgroundSpec(kind=setting, source_dir=source_dir, split=split if source_dir is None else "all")
    env = make_env(
        task,
        seed=_random_seed() if seed is None else seed,
        from_pixels=from_pixels,
        image_size=image_size,
        frame_stack=frame_stack,
        action_repeat=action_repeat,
        camera_id=camera_id,
        episode_length=episode_length,
        background=background,
    )
    return DMCGymEnv(env, render_mode=render_mode)
