# DMControl ball_in_cup catch (dm_control.suite domain/task). Action repeat: PlaNet's convention used by RAD/CURL.
name: cup_catch                 # short task name resolved by s2r_lightning.envs.resolve_task
action_repeat: 4          # env steps per policy step (reward summed over them)
critic_lr: null           # per-task critic lr for the agents that opt in (RAD, CURL, S2R: their YAML); null: theirs
actor_lr: null            # per-task actor lr, the same way
