"""Losses: modules or functions returning (loss, metrics)."""
