# S2R ablation: single-view CEB (N = 1, PI-SAC-like; Fig. 8c).
defaults:
  - s2r
  - _self_
name: s2r_ceb
aux:
  objective: ceb
  n_views: 1
