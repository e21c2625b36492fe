"""Learning: the networks, their losses, the training loop and checkpoints, evaluation."""
