"""Networks, losses, objectives, weights and checkpoints, precision, distributed training, run logs."""
