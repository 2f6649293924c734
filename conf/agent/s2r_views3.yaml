# S2R ablation: N = 3 views in MCEB (Fig. 8d).
defaults:
  - s2r
  - _self_
name: s2r_views3
aux:
  n_views: 3

