# S2R ablation: MIB objective: per-view KL only, no view-specific prediction (Fig. 8c).
defaults:
  - s2r
  - _self_
name: s2r_mib
aux:
  objective: mib
