# DMControl cheetah run (dm_control.suite domain/task). Action repeat: PlaNet's convention used by RAD/CURL.
name: cheetah_run                 # short task name resolved by s2r_lightning.envs.resolve_task
action_repeat: 4          # env steps per policy step (reward summed over them)
critic_lr: 2.0e-4         # RAD's cheetah script: critic and actor lr 2e-4, for the agents that opt in (RAD, CURL, S2R: their YAML)
actor_lr: 2.0e-4          # per-task actor lr, the same way
