# S2R ablation: a fixed beta_j = 1e-3 for every view instead of the exponential schedule (Fig. 8a).
defaults:
  - s2r
  - _self_
name: s2r_beta_fixed
aux:
  beta:
    start: 1.0e-3
    end: 1.0e-3
