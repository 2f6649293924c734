# Any other domain_task of dm_control.suite: `task=hopper_stand` is rewritten to this file with
# task.name set, by s2r_lightning.train. The action repeat comes from the domain's default.
name: ???                  # e.g. hopper_stand, point_mass_easy, quadruped_walk
action_repeat: null        # null: the domain's default (s2r_lightning.envs.DEFAULT_ACTION_REPEAT)
critic_lr: null            # null: the agent's critic learning rate
actor_lr: null            # per-task actor lr, the same way
