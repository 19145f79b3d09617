"""Training loop, evaluation, checkpoints and CLI helpers."""
