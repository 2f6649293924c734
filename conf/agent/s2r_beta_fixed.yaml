# S2R ablation of the schedule itself: a fixed beta_j = 1e-3 for every view instead of the exponential
# schedule. The paper's Fig. 8(a) compares beta values under its schedule (every experiment there
# uses the scheduler): agent.aux.beta.start / end / per_view set those.
defaults:
  - s2r
  - _self_
name: s2r_beta_fixed
aux:
  beta:
    start: 1.0e-3
    end: 1.0e-3
