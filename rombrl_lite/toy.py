"""The 1-D toy regression data set of the authors' notebook (the paper's toy figure,
docs/method.md §1, question 1).

f(x) = sin(2x + 2.6) + 0.75·sin(x), observed at seven points x = 0.5, 1.7, 3.8, 4.8, 5.5, 6.5,
7.8. The points are noiseless by default: the figure is about how far the models' spread grows
away from the data, and exact targets make that spread the only source of disagreement; pass
``noise_std`` > 0 for noisy targets. The plotting window [−2, 10] reaches 2.5 units beyond the data
on both sides, where an ensemble "collapses" and a posterior should not.
"""

from __future__ import annotations

import torch

TOY_X = (0.5, 1.7, 3.8, 4.8, 5.5, 6.5, 7.8)
"""The seven input locations of the authors' notebook."""
TOY_DOMAIN = (-2.0, 10.0)
"""The x range of the figure (data span [0.5, 7.8] plus margins)."""


def toy_function(x: torch.Tensor) -> torch.Tensor:
    """The true function f(x) = sin(2x + 2.6) + 0.75·sin(x)."""
    return torch.sin(2 * x + 2.6) + 0.75 * torch.sin(x)


def toy_data(noise_std: float = 0.0, generator: torch.Generator | None = None
             ) -> tuple[torch.Tensor, torch.Tensor]:
    """The seven points as ([7, 1], [7, 1]) float32 tensors; y = f(x) + N(0, noise_std²)."""
    if noise_std < 0:
        raise ValueError(f"noise_std must be >= 0, got {noise_std}")
    x = torch.tensor(TOY_X, dtype=torch.float32)[:, None]
    y = toy_function(x)
    if noise_std > 0:
        y = y + noise_std * torch.randn(y.shape, generator=generator)
    return x, y


def toy_grid(n: int = 400) -> torch.Tensor:
    """[n, 1] evenly spaced inputs over :data:`TOY_DOMAIN` (for plots and calibration)."""
    if n < 2:
        raise ValueError(f"n must be >= 2, got {n}")
    return torch.linspace(*TOY_DOMAIN, n)[:, None]
