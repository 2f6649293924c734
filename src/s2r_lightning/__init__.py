"""s2r-lightning: S2R (multi-view CEB) and SAC baselines from pixels on the DeepMind Control suite."""

__version__ = "0.1.0"
