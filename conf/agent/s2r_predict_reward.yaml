# S2R ablation: predict only the reward (Fig. 8b).
defaults:
  - s2r
  - _self_
name: s2r_predict_reward
aux:
  predict: reward
