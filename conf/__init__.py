"""Hydra configuration groups, installed as the package s2r_lightning.conf."""
