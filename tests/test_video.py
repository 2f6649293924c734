"""Evaluation videos: every render size gives a playable mp4."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def test_a_video_of_an_odd_render_size_is_written(tmp_path: Path) -> None:
    import imageio.v3 as iio
    from s2r_lightning.callbacks.evaluation import even_frames, write_mp4

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (85, 85, 3), dtype=np.uint8) for _ in range(4)]
    padded = even_frames(frames)
    assert padded[0].shape == (86, 86, 3) and np.array_equal(padded[1][:85, :85], frames[1])
    assert np.array_equal(padded[1][85, :85], frames[1][84])  # the last row repeated
    assert np.array_equal(padded[1][:85, 85], frames[1][:, 84])  # and the last column
    even = [f[:84, :84] for f in frames]
    assert even_frames(even) is even
    write_mp4(tmp_path / "v.mp4", frames, fps=10)  # H.264 in yuv420p: ffmpeg writes nothing for odd sides
    video = iio.imread(tmp_path / "v.mp4", plugin="FFMPEG")
    assert video.shape == (4, 86, 86, 3)
