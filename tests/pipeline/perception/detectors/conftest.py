"""One torch thread: on a shared, loaded CPU extra OpenMP threads only spin and slow tests down."""

import torch

torch.set_num_threads(1)
