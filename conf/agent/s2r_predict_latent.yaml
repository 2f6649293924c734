# S2R ablation: predict only the next latent (Fig. 8b).
defaults:
  - s2r
  - _self_
name: s2r_predict_latent
aux:
  predict: latent
