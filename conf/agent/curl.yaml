# CURL (Laskin, Srinivas and Abbeel 2020): RAD's pixel SAC plus a contrastive (InfoNCE) loss
# between two random crops of each observation. Facts: CURL (github.com/MishaLaskin/curl,
# commit 8416d6e); choices and deviations: docs/fidelity.md.
defaults:
  - _base
  - /aux_curl_schema@aux    # the types of aux's keys (s2r_lightning/schema.py)
  - _self_
name: curl
# RAD's scripts lower the learning rates per task (cheetah_run: 2e-4): the task's value where it
# sets one (conf/task/*.yaml), else 1e-3. A value given on the command line wins.
actor_lr: ${s2r_or:${task.actor_lr},1.0e-3}
critic_lr: ${s2r_or:${task.critic_lr},1.0e-3}
augment: crop                # 100x100 frames, two independent 84x84 crops: anchor (view 1) and positive (view 2)
crop_size: 84
# batch_size stays 128 (run.sh and the README; the S2R paper's Table 1 compares at 128). The
# author (github.com/MishaLaskin/curl/issues/15) says the final runs used 512:
# agent.batch_size=512 reproduces those.
aux:
  name: curl
  # The anchor is the critic's crop; keys come from the critic's target encoder under no_grad
  # (CURL's momentum encoder IS the Q-target encoder, moved by encoder_tau every 2 updates).
  # W: a learned 50x50 bilinear similarity (torch.rand init); no temperature, no projection head.
  lr: 1.0e-3                 # CURL's encoder_lr: one Adam over W and the online encoder
  beta1: 0.9                 # Adam's default betas, as the original's encoder / cpc optimisers
  # The original steps the encoder with two Adam optimisers per CURL update (open upstream:
  # github.com/MishaLaskin/curl/issues/20 and /28). false (ours): the intended single step.
  # true: the original's double step, kept to reproduce its numbers (a second Adam over the
  # encoder steps on the same gradient).
  encoder_double_step: false
