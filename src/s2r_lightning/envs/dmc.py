"""DeepMind Control suite environments from pixels: action repeat, frame stack, backgrounds.

Units: `episode_length` counts env steps (simulator control steps, the paper's unit); a policy
step is `action_repeat` env steps. dm_control's own time limit is switched off, so this wrapper
alone decides truncation: exactly after `episode_length // action_repeat` policy steps.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from .backgrounds import BackgroundMask, BackgroundSpec, composite, fit, make_background
from .rendering import CameraRenderer, ensure_gl_backend
from .types import Step

TASKS: dict[str, tuple[str, str]] = {
    "cartpole_swingup": ("cartpole", "swingup"),
    "cup_catch": ("ball_in_cup", "catch"),
    "cheetah_run": ("cheetah", "run"),
    "finger_spin": ("finger", "spin"),
    "reacher_easy": ("reacher", "easy"),
    "walker_walk": ("walker", "walk"),
    "walker_run": ("walker", "run"),
}
# PlaNet's per-domain values, used by RAD and CURL (the paper's base).
DEFAULT_ACTION_REPEAT: dict[str, int] = {
    "cartpole": 8,
    "finger": 2,
    "walker": 2,
    "cheetah": 4,
    "reacher": 4,
    "ball_in_cup": 4,
}
UNKNOWN_DOMAIN_ACTION_REPEAT = 4  # the most common value above (cheetah, reacher, ball_in_cup)
# Model arrays that suite tasks rewrite per episode (reacher's target, finger's target site,
# manipulator's bodies, quadruped's terrain, ...): part of an episode's state.
_EPISODE_MODEL_FIELDS = (
    "body_pos", "body_quat", "geom_pos", "geom_quat", "geom_size", "geom_rgba", "site_pos",
    "site_size", "site_rgba", "mat_rgba", "light_pos", "dof_damping", "wrap_prm", "hfield_data",
)  # fmt: skip


def resolve_task(name: str) -> tuple[str, str]:
    """A short name of TASKS, or any `domain_task` of dm_control.suite -> (domain, task)."""
    if name in TASKS:
        return TASKS[name]
    ensure_gl_backend()
    from dm_control import suite

    for domain, task in suite.ALL_TASKS:
        if name.replace("-", "_") == f"{domain}_{task}":
            return domain, task
    raise ValueError(
        f"unknown task {name!r}: `task` must be one of {', '.join(TASKS)} "
        "or any domain_task of dm_control.suite (e.g. point_mass_easy)"
    )


def default_action_repeat(domain: str) -> int:
    """The action repeat of `domain` (UNKNOWN_DOMAIN_ACTION_REPEAT outside the table)."""
    return DEFAULT_ACTION_REPEAT.get(domain, UNKNOWN_DOMAIN_ACTION_REPEAT)


def default_camera_id(domain: str) -> int:
    """Camera 0 everywhere (RAD), except quadruped's camera 0 which shows little: 2."""
    return 2 if domain == "quadruped" else 0


#: the bound dm_control reports for an actuator without a control range (MuJoCo's mjMAXVAL)
UNBOUNDED = 1e10


class ActionMap:
    """Agent actions in [-1, 1] -> the action spec's bounds, checking shape and finiteness.

    A spec with an unbounded actuator (lqr's tasks: +-1e10) is refused: the map would turn a
    policy's tanh output into forces of up to 1e10, and the first update's losses are non-finite."""

    def __init__(self, spec: Any, task: str) -> None:
        self.shape: tuple[int, ...] = tuple(spec.shape)
        self._low = np.broadcast_to(spec.minimum, self.shape).astype(np.float64)
        self._high = np.broadcast_to(spec.maximum, self.shape).astype(np.float64)
        bounds = np.concatenate([self._low, self._high])
        if not np.all(np.isfinite(bounds)) or np.any(np.abs(bounds) >= UNBOUNDED):
            raise ValueError(
                f"task.name={task!r} is invalid: its actuators are unbounded (action bounds "
                f"{self._low.min():g} to {self._high.max():g}), and actions in [-1, 1] are mapped onto the "
                "bounds; allowed: a task with bounded actions (every DMControl suite task but lqr's)"
            )
        # Skip the affine map when it is the identity: (a + 1) / 2 * 2 - 1 is not exact in floats.
        self._identity = bool(np.all(self._low == -1) and np.all(self._high == 1))

    def __call__(self, action: np.ndarray) -> np.ndarray:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != self.shape:
            raise ValueError(f"action must have shape {self.shape}, got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action}")
        action = np.clip(action, -1.0, 1.0)
        if self._identity:
            return action
        return self._low + (action + 1.0) * 0.5 * (self._high - self._low)


class FrameStack:
    """The last k frames (C, H, W); observation (k * C, H, W), newest frame last."""

    def __init__(self, k: int) -> None:
        self._frames: deque[np.ndarray] = deque(maxlen=k)

    def reset(self, frame: np.ndarray) -> None:
        self._frames.extend([frame] * self._frames.maxlen)  # maxlen drops the old episode

    def push(self, frame: np.ndarray) -> None:
        self._frames.append(frame)

    def observation(self) -> np.ndarray:
        return np.concatenate(self._frames, axis=0)

    def state_dict(self) -> list[np.ndarray]:
        return [frame.copy() for frame in self._frames]

    def load_state_dict(self, frames: list[np.ndarray]) -> None:
        self._frames.extend(np.array(frame, dtype=np.uint8) for frame in frames)


def _flat_state(observation: dict[str, Any]) -> np.ndarray:
    """dm_control's observation dict, in the task's (fixed) key order -> (D,) float32."""
    return np.concatenate([np.asarray(v, np.float32).ravel() for v in observation.values()])


class DMCEnv:
    """One dm_control task seen through pixels (or state), with action repeat and frame stack.

    Build it with make_env(). Every policy step renders once, after the last repeated physics
    step; with a background, a segmentation render adds the exact background mask (and the RGB
    render is not multisampled, so the two agree at the agent's edges).

    Attributes:
        observation_shape: (frame_stack * 3, H, W) uint8 pixels, or (D,) float32 state.
        frame_shape:       (3, H, W) one frame, or (D,).
        action_shape:      (A,); actions in [-1, 1], mapped onto the action spec's bounds.
        action_repeat:     env steps per policy step.
        frame_stack:       frames per observation (1 for state).
        max_policy_steps:  policy steps per episode (episode_length // action_repeat).
        policy_step_s:     simulated seconds per policy step (control timestep x action_repeat).
        physics:           the dm_control Physics (read it; stepping it bypasses the wrapper).
    """

    def __init__(self, env: Any, *, task: str, config: dict[str, Any], background: Any) -> None:
        self._env, self._task_name, self._config = env, task, config
        self.physics = env.physics
        self.action_repeat: int = config["action_repeat"]
        self.frame_stack: int = config["frame_stack"] if config["from_pixels"] else 1
        self.max_policy_steps: int = config["episode_length"] // self.action_repeat
        self.image_size: int = config["image_size"]
        self.camera_id: int = config["camera_id"]
        self.policy_step_s: float = float(env.control_timestep()) * self.action_repeat
        self._actions = ActionMap(env.action_spec(), task)
        self.action_shape: tuple[int, ...] = self._actions.shape
        self._renderer = CameraRenderer(self.physics, self.camera_id)
        self._background, self._mask = background, None
        if background is not None:
            self._mask = BackgroundMask(self.physics.model)
        self._stack = FrameStack(self.frame_stack)
        self._steps, self._needs_reset = 0, True
        if config["from_pixels"]:
            self.frame_shape: tuple[int, ...] = (3, self.image_size, self.image_size)
        else:
            spec = env.observation_spec()
            self.frame_shape = (sum(int(np.prod(s.shape)) for s in spec.values()),)
        self.observation_shape = (self.frame_stack * self.frame_shape[0], *self.frame_shape[1:])

    def render_frame(self, size: int | None = None) -> np.ndarray:
        """The current view, (size, size, 3) uint8 (default image_size), background included."""
        size = self.image_size if size is None else size
        _check_positive("size", size)
        rgb = self._renderer.rgb(size, size)
        if self._background is None:
            return rgb
        background = self._background.frame
        if background.shape[0] != size:
            background = fit(background, size)
        mask = self._mask(self._renderer.segmentation(size, size))
        return composite(rgb, mask, background)

    def _observe(self, timestep: Any, first: bool) -> np.ndarray:
        if not self._config["from_pixels"]:
            return _flat_state(timestep.observation)
        frame = self.render_frame().transpose(2, 0, 1).copy()  # channels first, contiguous
        if first:
            self._stack.reset(frame)
        else:
            self._stack.push(frame)
        return self._stack.observation()

    def reseed(self, seed: int) -> None:
        """Restart the task's and the background's random streams as make_env(seed=seed) starts
        them: the next reset() begins the episode a freshly made env of that seed would."""
        _check_seed(seed)
        self._env.task.random.seed(seed)  # dm_control's task RandomState, made from this seed
        if self._background is not None:
            self._background = make_background(self._config["background"], self.image_size, seed)
        self._needs_reset = True

    def reset(self) -> Step:
        """Start an episode (a new background too); the first frame fills the whole stack."""
        timestep = self._env.reset()
        self._steps, self._needs_reset = 0, False
        if self._background is not None:
            self._background.reset()
        return Step(self._observe(timestep, first=True), 0.0, False, False, True)

    def step(self, action: np.ndarray) -> Step:
        """Apply `action` (action_shape, in [-1, 1]) for action_repeat env steps."""
        if self._needs_reset:
            raise RuntimeError("call reset() first: the episode has ended or not started")
        control = self._actions(action)
        reward = 0.0
        for _ in range(self.action_repeat):
            timestep = self._env.step(control)
            reward += float(timestep.reward)
            if timestep.last():
                break
        self._steps += 1
        # dm_control's time limit is off, so a last timestep is the task's own termination.
        terminated = timestep.last() and timestep.discount == 0.0
        truncated = not terminated and (timestep.last() or self._steps >= self.max_policy_steps)
        self._needs_reset = terminated or truncated
        if self._background is not None:
            self._background.step()
        return Step(self._observe(timestep, first=False), reward, terminated, truncated, False)

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue the current episode bit-exactly on a fresh env."""
        import mujoco

        model = self.physics.model
        return {
            "task": self._task_name,
            "config": dict(self._config),
            "physics": self.physics.get_state(sig=mujoco.mjtState.mjSTATE_INTEGRATION),
            "model": {name: getattr(model, name).copy() for name in _EPISODE_MODEL_FIELDS},
            "task_random": self._env.task.random.get_state(),
            "steps": self._steps,
            "needs_reset": self._needs_reset,
            "frames": self._stack.state_dict(),
            "background": None if self._background is None else self._background.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue the episode saved by state_dict() (made by make_env with the same args)."""
        import mujoco

        mine = {"task": self._task_name, **self._config}
        theirs = {"task": state["task"], **state["config"]}
        if mine != theirs:
            raise ValueError(f"state_dict is for an env made with {theirs}, this one is {mine}")
        self._env.reset()  # so that dm_control steps next instead of resetting; overwritten below
        model = self.physics.model
        for name in _EPISODE_MODEL_FIELDS:
            np.copyto(getattr(model, name), state["model"][name])
        if model.nhfield:  # the GPU keeps its own copy of height fields
            contexts = self.physics.contexts
            with contexts.gl.make_current() as ctx:
                for i in range(model.nhfield):
                    ctx.call(mujoco.mjr_uploadHField, model.ptr, contexts.mujoco.ptr, i)
        self.physics.set_state(state["physics"], sig=mujoco.mjtState.mjSTATE_INTEGRATION)
        self.physics.forward()
        self._env.task.random.set_state(state["task_random"])
        self._steps, self._needs_reset = int(state["steps"]), bool(state["needs_reset"])
        self._stack.load_state_dict(state["frames"])
        if self._background is not None:
            self._background.load_state_dict(state["background"])

    def close(self) -> None:
        """Free the renderer's scenes and the physics' GL context."""
        self._renderer.close()
        self.physics.free()


def _check_positive(name: str, value: int, minimum: int = 1) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _check_seed(seed: int) -> None:
    """dm_control seeds a numpy RandomState: an integer in [0, 2**32)."""
    _check_positive("seed", seed, minimum=0)
    if seed >= 2**32:
        raise ValueError(f"seed must be < 2**32, got {seed}")


def make_env(
    task: str,
    *,
    seed: int,
    from_pixels: bool = True,
    image_size: int = 100,
    frame_stack: int = 3,
    action_repeat: int | None = None,
    camera_id: int | None = None,
    episode_length: int = 1000,
    background: BackgroundSpec | None = None,
) -> DMCEnv:
    """Build a DMCEnv for `task` (see resolve_task).

    seed seeds the task (dm_control task_kwargs random) and, through a separate stream, the
    background. action_repeat / camera_id default per domain (default_action_repeat,
    default_camera_id). frame_stack is 1 for state observations (from_pixels=False).
    """
    domain, task_name = resolve_task(task)
    action_repeat = default_action_repeat(domain) if action_repeat is None else action_repeat
    camera_id = default_camera_id(domain) if camera_id is None else camera_id
    _check_seed(seed)
    _check_positive("image_size", image_size)
    _check_positive("frame_stack", frame_stack)
    _check_positive("action_repeat", action_repeat)
    _check_positive("camera_id", camera_id, minimum=0)
    _check_positive("episode_length", episode_length, minimum=action_repeat)
    source = None if background is None else make_background(background, image_size, seed)
    ensure_gl_backend()
    from dm_control import suite

    env = suite.load(
        domain,
        task_name,
        task_kwargs={"random": seed, "time_limit": float("inf")},  # this wrapper truncates
        environment_kwargs={"flat_observation": False},
    )
    if camera_id >= env.physics.model.ncam:
        raise ValueError(f"env.camera_id={camera_id} is invalid for {domain}; allowed: null or 0..{env.physics.model.ncam - 1}")
    buffer = env.physics.model.vis.global_  # offscreen rendering cannot exceed the model's framebuffer
    largest = int(min(buffer.offwidth, buffer.offheight))
    if from_pixels and image_size > largest:
        raise ValueError(
            f"image_size={image_size} (agent.image_size, else env.image_size) is invalid for {domain}: MuJoCo's "
            f"offscreen framebuffer is {buffer.offwidth}x{buffer.offheight}; allowed: an integer in 16..{largest}"
        )
    if source is not None:
        # MuJoCo multisamples its RGB render (vis.quality.offsamples, 4 in the suite) and never its
        # segmentation render: an edge pixel the mask gives the agent would keep a blend with the
        # default sky or floor, a faint outline of the default scene on every background. Without
        # multisampling each pixel is the scene's own colour or the background's.
        env.physics.model.vis.quality.offsamples = 0  # before the first render creates the GL context
    config = {
        "from_pixels": bool(from_pixels),
        "image_size": int(image_size),
        "frame_stack": int(frame_stack),
        "action_repeat": int(action_repeat),
        "camera_id": int(camera_id),
        "episode_length": int(episode_length),
        "background": background,
    }
    return DMCEnv(env, task=task, config=config, background=source)
