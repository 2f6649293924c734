"""Replay storage and batched augmentation."""

from s2r_lightning.data.augment import (
    AUG_KINDS,
    center_crop,
    eval_transform,
    make_views,
    random_crop,
    random_translate,
)
from s2r_lightning.data.replay import FrameReplayBuffer, ReplayBatch
from s2r_lightning.data.storage import STORAGE_KINDS

__all__ = [
    "AUG_KINDS",
    "STORAGE_KINDS",
    "FrameReplayBuffer",
    "ReplayBatch",
    "center_crop",
    "eval_transform",
    "make_views",
    "random_crop",
    "random_translate",
]
