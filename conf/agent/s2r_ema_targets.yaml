# S2R ablation: latent targets through EMA copies of the view heads psi_j and the fusion f
# (z'_j = psi_bar_j(rho_bar(s'_j)), z' = f_bar(z'_1..z'_N)) instead of the paper-literal rho_bar(s'_j).
defaults:
  - s2r
  - _self_
name: s2r_ema_targets
aux:
  targets: ema_heads
