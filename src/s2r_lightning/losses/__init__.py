"""Losses: modules or functions returning (loss, metrics).

sac.py holds SAC's own losses; every other module here is an auxiliary representation loss in
the SAC module's aux slot (the contract: base.py), found by name through registry.py.

Adding an auxiliary loss `foo` takes one module and one agent file, nothing else:

1. losses/foo.py: a dataclass `FooAuxSchema` typing the keys of `agent.aux` (`name`, `lr`,
   `beta1` and the loss's own; every value MISSING: the YAML holds them), and the loss class
   decorated with `@register("foo", schema=FooAuxSchema)`, subclassing base.AuxLoss:
   `forward(batch, encoder, target_encoder) -> (loss, metrics)`,
   `from_config(agent_cfg, *, feature_dim, action_dim, obs_shape)` reading `agent_cfg.aux`,
   optionally `check_config(cfg)` (one-line ConfigErrors for bad values, s2r_lightning.checks)
   and the contract's class attributes (`n_views`, `updates_encoder`, `steps_before_actor`,
   `extra_encoder_steps`).
2. conf/agent/foo.yaml: `defaults: [_base, /aux_foo_schema@aux, _self_]`, `name: foo` and
   `aux: {name: foo, lr: ..., beta1: ..., <its keys with their values and comments>}`.

`agent=foo` then composes (typed by the schema), validates (config.validate runs check_config),
builds (build.aux_loss -> FooLoss.from_config) and trains; agent.aux.name=foo is offered by the
config errors' "allowed" lists.
"""
