"""Random block grids shared by the grid-search tests (exact A*, differentiable A*)."""

import numpy as np


def random_blocks(seed, size=32, n_blocks=12):
    """A grid with random rectangular blocks (True = free)."""
    rng = np.random.default_rng(seed)
    free = np.ones((size, size), bool)
    for _ in range(n_blocks):
        r, c = rng.integers(0, size - 3, 2)
        h, w = rng.integers(1, size // 4, 2)
        free[r : r + h, c : c + w] = False
    return free
