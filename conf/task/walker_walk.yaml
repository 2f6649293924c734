# DMControl walker walk (dm_control.suite domain/task). Action repeat: PlaNet's convention used by RAD/CURL.
name: walker_walk                 # short task name resolved by s2r_lightning.envs.resolve_task
action_repeat: 2          # env steps per policy step (reward summed over them)
critic_lr: null           # per-task critic learning rate override (null: the agent's; RAD used 2e-4 for cheetah)
actor_lr: null            # per-task actor learning rate override (null: the agent's)
