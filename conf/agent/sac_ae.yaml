# SAC+AE (Yarats et al. 2019): pixel SAC whose encoder is also trained to reconstruct the
# observation through a deconvolutional decoder (a regularised autoencoder, no augmentation).
# Facts: pytorch_sac_ae (github.com/denisyarats/pytorch_sac_ae, 7fa560e); docs/fidelity.md.
defaults:
  - _base
  - /aux_sac_ae_schema@aux    # the types of aux's keys (s2r_lightning/schema.py)
  - _self_
name: sac_ae
augment: identity            # no augmentation: the encoder sees the 84x84 frames as rendered
image_size: 84               # rendered at 84x84 directly (SAC-AE's train.py)
feature_tanh: true           # SAC-AE's encoder: fc -> LayerNorm -> tanh
aux:
  name: sac_ae
  lr: 1.0e-3                 # encoder_lr = decoder_lr = 1e-3: one Adam, decoder and encoder groups
  beta1: 0.9                 # Adam's default betas, as the original's encoder / decoder optimisers
  bits: 5                    # reconstruction target: the obs quantised to 5 bits + uniform dequantisation noise - 0.5
  latent_lambda: 1.0e-6      # decoder_latent_lambda: weight of the L2 penalty 0.5 ||h||^2 on the latent
  decoder_weight_decay: 1.0e-7  # decoder_weight_lambda: coupled L2 (Adam weight_decay) on the decoder only
