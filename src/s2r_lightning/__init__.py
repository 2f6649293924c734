"""s2r-lightning: S2R (multi-view CEB) and SAC baselines from pixels on the DeepMind Control suite."""

from typing import Any

__version__ = "0.1.0"
__all__ = ["load_policy"]


def __getattr__(name: str) -> Any:
    # `from s2r_lightning import load_policy` without importing torch on `import s2r_lightning`
    if name == "load_policy":
        from s2r_lightning.policy import load_policy

        return load_policy
    raise AttributeError(f"module 's2r_lightning' has no attribute {name!r}")
