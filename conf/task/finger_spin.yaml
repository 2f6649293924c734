# DMControl finger spin (dm_control.suite domain/task). Action repeat: PlaNet's convention used by RAD/CURL.
name: finger_spin                 # short task name resolved by s2r_lightning.envs.resolve_task
action_repeat: 2          # env steps per policy step (reward summed over them)
critic_lr: null           # per-task critic lr for the agents that opt in (RAD, CURL, S2R: their YAML); null: theirs
actor_lr: null            # per-task actor lr, the same way
