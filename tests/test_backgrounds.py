"""Distractor backgrounds: exact compositing, per-episode draws, video cadence, user media."""

from __future__ import annotations

import os
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from s2r_lightning.envs import BUILTIN_PHOTOS, BackgroundSpec, make_background, make_env
from s2r_lightning.envs import backgrounds as bg
from s2r_lightning.envs.rendering import CameraRenderer

SIZE = 32


def _mask(physics, size: int = SIZE) -> np.ndarray:
    """Skybox or plane-geom pixels, computed here independently of the package."""
    import mujoco

    seg = physics.render(size, size, camera_id=0, segmentation=True)
    planes = np.flatnonzero(physics.model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE)
    is_geom = seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM
    return (seg[..., 0] == -1) | (is_geom & np.isin(seg[..., 0], planes))


def _newest(step) -> np.ndarray:
    return step.obs[-3:].transpose(1, 2, 0)


def _actions(n: int, dim: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.uniform(-1, 1, dim) for _ in range(n)]


def test_spec_validation() -> None:
    for kwargs, key in [
        ({"kind": "noise"}, "kind"),
        ({"kind": "image", "split": "test"}, "split"),
        ({"kind": "video", "video_frames": 1}, "video_frames"),
    ]:
        with pytest.raises(ValueError, match=f"setting.background.{key}"):
            BackgroundSpec(**kwargs)


def test_builtin_photos_are_disjoint_and_load() -> None:
    train, evals = bg.builtin_photo_paths("train"), bg.builtin_photo_paths("eval")
    assert set(train).isdisjoint(evals) and len(train) == len(BUILTIN_PHOTOS["train"])
    assert sorted(bg.builtin_photo_paths("all")) == sorted(train + evals)
    for path in train + evals:
        frame = bg._fitted_photo(path, 64)  # textures (brick) flatten below that
        assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8 and frame.std() > 5


@pytest.mark.parametrize(
    ("task", "kind"), [("cartpole_swingup", "video"), ("reacher_easy", "image")]
)
def test_distractor_changes_only_background_pixels(task: str, kind: str) -> None:
    plain = make_env(task, seed=0, image_size=SIZE)
    plain.physics.model.vis.quality.offsamples = 0  # as a distracted env renders: no multisampling
    distracted = make_env(task, seed=0, image_size=SIZE, background=BackgroundSpec(kind))
    source = make_background(BackgroundSpec(kind), SIZE, seed=0)  # the env's twin source
    pairs = [(plain.reset(), distracted.reset())]
    source.reset()
    for action in _actions(3, plain.action_shape[0]):
        pairs.append((plain.step(action), distracted.step(action)))
    for i, (a, b) in enumerate(pairs):
        if i:
            source.step()
        if i == len(pairs) - 1:  # the mask below needs the physics state of this step
            mask = _mask(plain.physics)
            assert 0.3 < mask.mean() < 0.99  # the agent is never background
            np.testing.assert_array_equal(_newest(a)[~mask], _newest(b)[~mask])
            np.testing.assert_array_equal(_newest(b)[mask], source.frame[mask])
            assert (_newest(a)[mask] != _newest(b)[mask]).any(axis=-1).mean() > 0.5


@pytest.mark.parametrize("kind", ["image", "video"])
def test_a_background_leaves_no_outline_of_the_default_scene(kind: str) -> None:
    """The default setting renders as the suite does (multisampled); a distracted env's agent
    pixels are the scene's own colours, unblended with the default sky and floor it replaces."""
    default = make_env("cartpole_swingup", seed=0, image_size=SIZE)
    distracted = make_env("cartpole_swingup", seed=0, image_size=SIZE, background=BackgroundSpec(kind))
    assert default.physics.model.vis.quality.offsamples == 4
    a, b = default.reset(), distracted.reset()
    for action in _actions(2, default.action_shape[0]):
        a, b = default.step(action), distracted.step(action)
    agent = ~_mask(default.physics)
    edge = agent & ~(np.roll(agent, 1, 0) & np.roll(agent, -1, 0) & np.roll(agent, 1, 1) & np.roll(agent, -1, 1))
    blended = (_newest(a) != _newest(b)).any(axis=-1)
    # multisampled, the agent's edge pixels mix in the default scene's colours; inside it none do
    assert blended[edge].mean() > 0.2 and not blended[agent & ~edge].any()


def test_rgb_render_unchanged_by_segmentation_render() -> None:
    env = make_env("walker_walk", seed=0, image_size=SIZE, background=BackgroundSpec("image"))
    env.reset()
    physics = env.physics
    reference = physics.render(SIZE, SIZE, camera_id=0)
    renderer = CameraRenderer(physics, camera_id=0)
    np.testing.assert_array_equal(renderer.rgb(SIZE, SIZE), reference)  # kept camera == fresh
    renderer.segmentation(SIZE, SIZE)
    np.testing.assert_array_equal(renderer.rgb(SIZE, SIZE), reference)
    np.testing.assert_array_equal(physics.render(SIZE, SIZE, camera_id=0), reference)
    renderer.close()


def test_image_background_new_per_episode_still_within_one() -> None:
    env = make_env("cartpole_swingup", seed=0, image_size=SIZE, background=BackgroundSpec("image"))
    episodes = []
    for _ in range(3):
        first = env.reset()
        mask0 = _mask(env.physics)
        later = env.step(np.ones(1))
        both = mask0 & _mask(env.physics)
        np.testing.assert_array_equal(_newest(first)[both], _newest(later)[both])
        episodes.append((_newest(first), mask0))
    for (frame_a, mask_a), (frame_b, mask_b) in zip(episodes, episodes[1:], strict=False):
        both = mask_a & mask_b
        assert (frame_a[both] != frame_b[both]).any(axis=-1).mean() > 0.5


def test_video_ping_pong_one_frame_per_step() -> None:
    clip = np.arange(4, dtype=np.uint8)[:, None, None, None] * np.ones((4, 2, 2, 3), np.uint8)
    source = bg.VideoBackground(1, lambda index, seed: clip, np.random.default_rng(0))
    source.reset()
    seen = [int(source.frame[0, 0, 0])]
    for _ in range(8):
        source.step()
        seen.append(int(source.frame[0, 0, 0]))
    assert all(abs(b - a) == 1 for a, b in zip(seen, seen[1:], strict=False))
    assert {0, 3} <= set(seen[:7])  # a full bounce within one period (6 steps)


def test_background_rng_follows_seed() -> None:
    def frames(seed: int) -> list[np.ndarray]:
        source = make_background(BackgroundSpec("image", split="all"), 8, seed)
        out = []
        for _ in range(5):
            source.reset()
            out.append(source.frame.copy())
        return out

    same = [np.array_equal(a, b) for a, b in zip(frames(1), frames(1), strict=True)]
    other = [np.array_equal(a, b) for a, b in zip(frames(1), frames(2), strict=True)]
    assert all(same) and not all(other)


def test_mask_selects_planes_by_geom_type() -> None:
    import mujoco

    model = make_env("reacher_easy", seed=0, from_pixels=False).physics.model
    wall, arm = model.name2id("wall_x", "geom"), model.name2id("arm", "geom")
    ground = model.name2id("ground", "geom")
    geom, tendon = int(mujoco.mjtObj.mjOBJ_GEOM), int(mujoco.mjtObj.mjOBJ_TENDON)
    seg = np.array([[[-1, -1], [wall, geom], [arm, geom], [ground, tendon]]], np.int32)
    np.testing.assert_array_equal(bg.BackgroundMask(model)(seg), [[True, True, False, False]])


def _solid(level: int, h: int = 40, w: int = 56) -> np.ndarray:
    return np.full((h, w, 3), level, np.uint8)


def test_user_image_dir(tmp_path: Path) -> None:
    levels = (30, 130, 230)
    for i, level in enumerate(levels):
        iio.imwrite(tmp_path / f"photo{i}.png", _solid(level))
    (tmp_path / "notes.txt").write_text("not an image")
    spec = BackgroundSpec("image", source_dir=str(tmp_path))
    env = make_env("cartpole_swingup", seed=0, image_size=SIZE, background=spec)
    seen = []
    for _ in range(3):
        frame = _newest(env.reset())[_mask(env.physics)]
        assert len(np.unique(frame)) == 1 and frame[0, 0] in levels
        seen.append(int(frame[0, 0]))
    assert seen[0] != seen[1] != seen[2]


@pytest.mark.parametrize("ext", ["gif", "mp4"])
def test_user_video_dir(tmp_path: Path, ext: str) -> None:
    levels = np.arange(0, 240, 40)  # 6 frames of distinct solid grey levels
    frames = np.stack([_solid(int(v), 48, 64) for v in levels])
    if ext == "gif":
        iio.imwrite(tmp_path / "clip.gif", frames, duration=100, loop=0)
    else:
        iio.imwrite(tmp_path / "clip.mp4", frames, fps=10, plugin="FFMPEG", macro_block_size=16)
    spec = BackgroundSpec("video", source_dir=str(tmp_path))
    env = make_env("cartpole_swingup", seed=0, image_size=SIZE, background=spec)
    indices = []
    for i in range(5):
        step = env.reset() if i == 0 else env.step(np.zeros(1))
        background = _newest(step)[_mask(env.physics)].astype(float)
        assert background.std() < 8  # one solid frame of the clip (mp4 is lossy)
        indices.append(int(np.argmin(np.abs(levels - background.mean()))))
        assert abs(levels[indices[-1]] - background.mean()) < 10
    # One frame per policy step, ping-pong at the ends: the frame index moves by exactly one.
    assert all(abs(b - a) == 1 for a, b in zip(indices, indices[1:], strict=False)), indices


def test_decoding_is_bounded_and_reads_avi(tmp_path: Path, monkeypatch) -> None:
    frames = np.stack([_solid(10 * i, 48, 64) for i in range(12)])
    path = os.fspath(tmp_path / "clip.avi")
    iio.imwrite(path, frames, fps=10, plugin="FFMPEG", codec="mjpeg", macro_block_size=16)
    monkeypatch.setattr(bg, "MAX_CLIP_FRAMES", 5)
    assert bg._decoded_clip(path, 16).shape == (5, 16, 16, 3)


def test_missing_or_empty_source_dir(tmp_path: Path) -> None:
    iio.imwrite(tmp_path / "photo.png", _solid(0))
    cases = [
        ("image", tmp_path / "missing", "images"),
        ("image", tmp_path / "empty", "images"),
        ("video", tmp_path, "videos"),  # only a png: no video
    ]
    (tmp_path / "empty").mkdir()
    for kind, directory, what in cases:
        spec = BackgroundSpec(kind, source_dir=str(directory))
        with pytest.raises(ValueError, match=f"setting.background.source_dir.*{what}"):
            make_env("cartpole_swingup", seed=0, image_size=SIZE, background=spec)


def test_a_source_dir_under_home_is_found_as_the_config_check_finds_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from s2r_lightning.envs.backgrounds import IMAGE_EXTENSIONS, _list_media

    monkeypatch.setenv("HOME", str(tmp_path))
    (tmp_path / "pics").mkdir()
    (tmp_path / "pics" / "a.png").write_bytes(b"")
    assert _list_media("~/pics", IMAGE_EXTENSIONS, "images") == [str(tmp_path / "pics" / "a.png")]
    with pytest.raises(ValueError, match=r"^setting\.background\.eval_source_dir='~/none' is invalid; allowed: a directory"):
        _list_media("~/none", IMAGE_EXTENSIONS, "images", "setting.background.eval_source_dir")
