"""Learning OT maps: the max-min objective, the trainer, checkpoints and maps."""
