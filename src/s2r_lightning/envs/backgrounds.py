"""Distractor backgrounds (paper Sec. 5.1: image and natural-video settings) and exact compositing.

A background replaces exactly the skybox and the plane geoms (floor / ground / reacher's walls),
found with a segmentation render, so every other pixel equals the default render bit for bit.
Colour keys (DBC's blue-dominant mask, DMC-GB's green screen) leak into the agent on the stock
suite, hence not used.

Built-in sources need no network: natural photographs shipped in the scikit-image and
scikit-learn wheels, with disjoint train and eval sets. The built-in "video" is a smooth random
pan and zoom over one of those photographs, a stand-in for the Kinetics "arranging flowers"
clips the paper uses; give real clips with `source_dir`.
"""

from __future__ import annotations

import functools
import importlib.util
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import imageio.v3 as iio
import numpy as np
from PIL import Image

# (package, folder inside it, file). Train and eval are disjoint; the stereo motorcycle pair
# stays together so no near-duplicate crosses the split. Excluded: synthetic images, text,
# microscopy / medical scans and silhouettes (color, horse, cell, retina, page, ...).
BUILTIN_PHOTOS: dict[str, tuple[tuple[str, str, str], ...]] = {
    "train": (
        ("skimage", "data", "astronaut.png"),
        ("skimage", "data", "camera.png"),
        ("skimage", "data", "chelsea.png"),
        ("skimage", "data", "coffee.png"),
        ("skimage", "data", "rocket.jpg"),
        ("skimage", "data", "motorcycle_left.png"),
        ("skimage", "data", "motorcycle_right.png"),
        ("skimage", "data", "brick.png"),
        ("skimage", "data", "grass.png"),
        ("sklearn", "datasets/images", "china.jpg"),
    ),
    "eval": (
        ("skimage", "data", "coins.png"),
        ("skimage", "data", "gravel.png"),
        ("skimage", "data", "hubble_deep_field.jpg"),
        ("skimage", "data", "moon.png"),
        ("sklearn", "datasets/images", "flower.jpg"),
    ),
}
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
VIDEO_EXTENSIONS = (".mp4", ".avi", ".gif")
MAX_CLIP_FRAMES = 300  # frames decoded per user clip (from its start), bounding memory and time
_SPEC_KEY = "setting.background"


@dataclass(frozen=True)
class BackgroundSpec:
    """Which distractor background an environment shows.

    kind:         "image" (a new photograph each episode) or "video" (a new clip each episode,
                  one frame per policy step, from a random start frame, ping-pong at the ends).
    source_dir:   a directory of images (png/jpg/jpeg) or videos (mp4/avi/gif); None = built-in.
    split:        built-in sources only: "train", "eval" (disjoint photographs) or "all". A user
                  directory is used whole: give the eval env its own directory for disjointness.
    video_frames: frames in one built-in synthetic clip.
    """

    kind: str
    source_dir: str | None = None
    split: str = "train"
    video_frames: int = 100

    def __post_init__(self) -> None:
        if self.kind not in ("image", "video"):
            raise ValueError(f"{_SPEC_KEY}.kind must be 'image' or 'video', got {self.kind!r}")
        if self.split not in ("train", "eval", "all"):
            raise ValueError(f"{_SPEC_KEY}.split must be train, eval or all, got {self.split!r}")
        if self.video_frames < 2:
            raise ValueError(f"{_SPEC_KEY}.video_frames must be >= 2, got {self.video_frames}")


def builtin_photo_paths(split: str) -> list[str]:
    """Absolute paths of the built-in photographs of `split` ("train", "eval" or "all")."""
    splits = ("train", "eval") if split == "all" else (split,)
    paths = []
    for package, folder, name in (entry for s in splits for entry in BUILTIN_PHOTOS[s]):
        spec = importlib.util.find_spec(package)  # locates the wheel without importing it
        if spec is None or not spec.submodule_search_locations:
            raise ValueError(f"built-in backgrounds need the {package} package installed")
        paths.append(os.path.join(spec.submodule_search_locations[0], folder, name))
    return paths


def _rgb(image: np.ndarray) -> np.ndarray:
    """Any decoded image (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) -> (H, W, 3) uint8."""
    image = np.asarray(image)
    if image.dtype != np.uint8:
        top = np.iinfo(image.dtype).max if image.dtype.kind in "iu" else 1.0  # floats: [0, 1]
        image = np.clip(image.astype(np.float64) * (255.0 / top), 0, 255).round().astype(np.uint8)
    if image.ndim == 2:
        image = image[..., None]
    image = image[..., :3]
    return np.repeat(image, 3, axis=2) if image.shape[2] == 1 else image


def fit(image: np.ndarray, size: int, box: tuple[float, ...] | None = None) -> np.ndarray:
    """Resize (H, W, 3) uint8 to (size, size, 3), anti-aliased; `box` (x0, y0, x1, y1) picks
    the source region, by default the centred square (cover, no distortion)."""
    if box is None:
        h, w = image.shape[:2]
        side = min(h, w)
        box = ((w - side) / 2, (h - side) / 2, (w + side) / 2, (h + side) / 2)
    pil = Image.fromarray(image)
    return np.asarray(pil.resize((size, size), Image.Resampling.BILINEAR, box=box))


def _read_only(array: np.ndarray) -> np.ndarray:
    array.flags.writeable = False  # cached and shared between environments
    return array


@functools.lru_cache(maxsize=32)
def _photo(path: str) -> np.ndarray:
    return _read_only(_rgb(iio.imread(path)))


@functools.lru_cache(maxsize=64)
def _fitted_photo(path: str, size: int) -> np.ndarray:
    return _read_only(fit(_photo(path), size))


@functools.lru_cache(maxsize=4)
def _synthetic_clip(path: str, size: int, frames: int, seed: int) -> np.ndarray:
    """(frames, size, size, 3): a smooth pan and zoom over one photograph, random per seed."""
    photo = _photo(path)
    h, w = photo.shape[:2]
    rng = np.random.default_rng(seed)
    zoom = rng.uniform(0.45, 0.9, size=2) * min(h, w)  # window side at the start / end
    where = rng.uniform(0.0, 1.0, size=(2, 2))  # window position as a fraction of free room
    # Cosine ease: velocity is 0 at both ends, so the ping-pong loop has no jerk.
    ease = 0.5 - 0.5 * np.cos(np.pi * np.arange(frames) / (frames - 1))
    clip = np.empty((frames, size, size, 3), np.uint8)
    for t, s in enumerate(ease):
        side = zoom[0] + (zoom[1] - zoom[0]) * s
        fx, fy = where[0] + (where[1] - where[0]) * s
        x0, y0 = fx * (w - side), fy * (h - side)
        clip[t] = fit(photo, size, box=(x0, y0, x0 + side, y0 + side))
    return _read_only(clip)


@functools.lru_cache(maxsize=8)
def _decoded_clip(path: str, size: int) -> np.ndarray:
    """(T, size, size, 3), T <= MAX_CLIP_FRAMES, from the start of a user's video file."""
    plugin = None if path.lower().endswith(".gif") else "FFMPEG"
    frames = []
    for frame in iio.imiter(path, plugin=plugin):
        frames.append(fit(_rgb(frame), size))
        if len(frames) == MAX_CLIP_FRAMES:
            break
    if not frames:
        raise ValueError(f"{_SPEC_KEY}.source_dir: video {path!r} has no frames")
    return _read_only(np.stack(frames))


def _list_media(source_dir: str, extensions: tuple[str, ...], what: str, key: str = _SPEC_KEY + ".source_dir") -> list[str]:
    """Sorted media files of `source_dir` (`~` expanded, as the config check expands it);
    ValueError naming the config key `key` if there are none."""
    folder = os.path.expanduser(source_dir)
    names = sorted(os.listdir(folder)) if os.path.isdir(folder) else []
    paths = [os.path.join(folder, n) for n in names if n.lower().endswith(extensions)]
    if not paths:
        raise ValueError(
            f"{key}={source_dir!r} is invalid; allowed: a directory containing {what} "
            f"({'/'.join(e[1:] for e in extensions)} files)"
        )
    return paths


def _draw_other(rng: np.random.Generator, n: int, previous: int) -> int:
    """A uniform index in [0, n) other than `previous` (when there is a choice)."""
    if n == 1 or previous < 0:
        return int(rng.integers(n))
    return (previous + 1 + int(rng.integers(n - 1))) % n


class ImageBackground:
    """A photograph per episode, never the previous episode's: frame is (size, size, 3) uint8."""

    def __init__(self, paths: list[str], size: int, rng: np.random.Generator) -> None:
        self._paths, self._size, self._rng = paths, size, rng
        self._index = -1

    def reset(self) -> None:
        """Start an episode: draw a new photograph."""
        self._index = _draw_other(self._rng, len(self._paths), self._index)

    def step(self) -> None:
        """One policy step: a still image does not change."""

    @property
    def frame(self) -> np.ndarray:
        return _fitted_photo(self._paths[self._index], self._size)

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self._rng.bit_generator.state, "index": self._index}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._rng.bit_generator.state = state["rng"]
        self._index = int(state["index"])


class VideoBackground:
    """A clip per episode from a random start frame, one frame per policy step, ping-pong at the
    clip's ends (no jump cut). `load_clip(index, seed)` returns (T, size, size, 3) uint8."""

    def __init__(
        self, n_clips: int, load_clip: Callable[[int, int], np.ndarray], rng: np.random.Generator
    ) -> None:
        self._n_clips, self._load_clip, self._rng = n_clips, load_clip, rng
        self._index, self._seed, self._position = -1, 0, 0
        self._clip: np.ndarray | None = None

    def reset(self) -> None:
        """Start an episode: draw a new clip and a random start frame."""
        self._index = _draw_other(self._rng, self._n_clips, self._index)
        self._seed = int(self._rng.integers(2**31))
        self._clip = self._load_clip(self._index, self._seed)
        self._position = int(self._rng.integers(len(self._clip)))

    def step(self) -> None:
        """One policy step: advance one frame."""
        self._position += 1

    @property
    def frame(self) -> np.ndarray:
        if self._clip is None:
            raise RuntimeError("VideoBackground.reset() must be called before reading a frame")
        n = len(self._clip)
        period = max(2 * n - 2, 1)
        t = self._position % period
        return self._clip[t if t < n else period - t]

    def state_dict(self) -> dict[str, Any]:
        return {
            "rng": self._rng.bit_generator.state,
            "index": self._index,
            "seed": self._seed,
            "position": self._position,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._rng.bit_generator.state = state["rng"]
        self._index, self._seed = int(state["index"]), int(state["seed"])
        self._position = int(state["position"])
        self._clip = self._load_clip(self._index, self._seed) if self._index >= 0 else None


Background = ImageBackground | VideoBackground

#: what a corrupt, truncated, empty or mislabelled media file raises from imageio / PIL / ffmpeg
_DECODE_ERRORS = (OSError, ValueError, RuntimeError, SyntaxError, EOFError, IndexError)


def verify_sources(spec: BackgroundSpec, key: str = _SPEC_KEY + ".source_dir") -> int:
    """Decode every image (or the first frame of every video) of a user's source directory, so a
    bad file is a one-line error naming it before the run starts; returns the number checked.
    The built-in sources (source_dir None) ship with their packages and are not re-checked."""
    if spec.source_dir is None:
        return 0
    if spec.kind == "image":
        paths = _list_media(spec.source_dir, IMAGE_EXTENSIONS, "images", key)
        for path in paths:
            try:
                image = iio.imread(path)
            except _DECODE_ERRORS as err:
                raise ValueError(f"{key}: cannot decode image {path!r} (corrupt, truncated or not an image: "
                                 f"{type(err).__name__}); allowed: readable png/jpg files") from None
            if image.ndim not in (2, 3) or min(image.shape[:2]) < 1:
                raise ValueError(f"{key}: image {path!r} has shape {image.shape}; allowed: a 2-D gray or RGB(A) image")
        return len(paths)
    paths = _list_media(spec.source_dir, VIDEO_EXTENSIONS, "videos", key)
    for path in paths:
        plugin = None if path.lower().endswith(".gif") else "FFMPEG"
        try:
            first = next(iter(iio.imiter(path, plugin=plugin)), None)
        except _DECODE_ERRORS as err:
            # imageio's own message for a broken mp4 suggests installing pyav, which would not help
            raise ValueError(f"{key}: cannot open video {path!r} (corrupt, truncated or not a video: "
                             f"{type(err).__name__}); allowed: readable mp4/avi/gif files") from None
        if first is None:
            raise ValueError(f"{key}: video {path!r} has no frames; allowed: a video with at least one frame")
    return len(paths)


def make_background(spec: BackgroundSpec, size: int, seed: int) -> Background:
    """The background source of `spec` at `size` x `size`, its RNG derived from `seed`."""
    # A separate stream from the seed, so backgrounds never correlate with the task's RNG.
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xB6]))
    if spec.kind == "image":
        if spec.source_dir is None:
            return ImageBackground(builtin_photo_paths(spec.split), size, rng)
        return ImageBackground(_list_media(spec.source_dir, IMAGE_EXTENSIONS, "images"), size, rng)
    if spec.source_dir is None:
        photos = builtin_photo_paths(spec.split)
        return VideoBackground(
            len(photos), lambda i, s: _synthetic_clip(photos[i], size, spec.video_frames, s), rng
        )
    videos = _list_media(spec.source_dir, VIDEO_EXTENSIONS, "videos")
    return VideoBackground(len(videos), lambda i, s: _decoded_clip(videos[i], size), rng)


class BackgroundMask:
    """Which pixels are background in a segmentation render of `model`.

    Background = skybox (id -1) or a geom of type plane (floors, grounds, reacher's walls:
    selected by type, not by name, since the suite names them differently).
    """

    def __init__(self, model: Any) -> None:
        import mujoco  # after ensure_gl_backend(): importing mujoco binds its GL platform

        # geom id -> is a plane; the extra last entry (False) is where non-geom pixels look.
        self._planes = np.append(model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE, False)
        self._geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)

    def __call__(self, segmentation: np.ndarray) -> np.ndarray:
        """(H, W, 2) int32 (object id, object type) -> (H, W) bool."""
        ids, types = segmentation[..., 0], segmentation[..., 1]
        geom_ids = np.where(types == self._geom_type, ids, len(self._planes) - 1)
        return (ids == -1) | self._planes[geom_ids]


def composite(rgb: np.ndarray, mask: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Paste `background` (H, W, 3) into `rgb` (H, W, 3) where `mask` (H, W); in place."""
    np.copyto(rgb, background, where=mask[..., None])
    return rgb
