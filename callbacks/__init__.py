"""Lightning callbacks of s2r-lightning (installed as s2r_lightning.callbacks)."""

from s2r_lightning.callbacks.beta_schedule import BetaSchedule, ExponentialSchedule
from s2r_lightning.callbacks.checkpoint import EnvStepCheckpoint
from s2r_lightning.callbacks.evaluation import Evaluation
from s2r_lightning.callbacks.graceful_stop import GracefulStop
from s2r_lightning.callbacks.progress import EnvStepProgress, TrainEpisodeLogger
from s2r_lightning.callbacks.target_ema import TargetEMA, soft_update

__all__ = [
    "BetaSchedule",
    "EnvStepCheckpoint",
    "EnvStepProgress",
    "Evaluation",
    "ExponentialSchedule",
    "GracefulStop",
    "TargetEMA",
    "TrainEpisodeLogger",
    "soft_update",
]
