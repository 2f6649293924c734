"""Neural networks: nn.Modules only, no losses or optimisers."""
