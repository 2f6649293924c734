# S2R ablation: N = 4 views in MCEB (Fig. 8d).
defaults:
  - s2r
  - _self_
name: s2r_views4
aux:
  n_views: 4

