"""Model-ensemble (ME) baseline of docs/method.md §3: k probabilistic networks, same loss.

Each member is the BNN's network with its learned noise Q and priors, trained by Adam on the
same negative log posterior (so each is a MAP probabilistic network). Members differ only by
their initialisation and minibatch order. They are trained side by side as one stacked network
(one batched forward per step); since Adam is elementwise and the summed cost separates over
members, that is exactly k independent trainings.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from .bnn import ModelConfig, StackedRegressor
from .checks import check_int
from .models import SampledModels
from .precision import DEFAULT_DEVICE


@dataclass(frozen=True)
class EnsembleConfig(ModelConfig):
    """ME settings on top of :class:`~rombrl_lite.bnn.ModelConfig` (Adam lr 1e-3, 3000 steps)."""

    members: int = 5
    """k, the number of networks. Paper: 5 (toy figure: 5, 10, 20)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_int("members", self.members, 1)


class Ensemble(StackedRegressor):
    """``fit(x, y)``: ``adam_steps`` Adam steps on every member, warm-started at each fit."""

    def __init__(self, in_dim: int, out_dim: int, config: EnsembleConfig | None = None,
                 seed: int = 0, progress: bool = False, ignore_inputs: tuple[int, ...] = (),
                 device: torch.device | str = DEFAULT_DEVICE) -> None:
        config = config or EnsembleConfig()
        super().__init__(in_dim, out_dim, config, members=config.members, seed=seed,
                         progress=progress, ignore_inputs=ignore_inputs, device=device)

    def fit(self, x, y) -> SampledModels:
        """x: [N, in] (dynamics: [s, a]); y: [N, out] (dynamics: s'). Returns the k members."""
        xs, ys = self.widen_and_scale(x, y)
        return self.fit_cost(lambda: self.batch_cost(xs, ys), xs.shape[0])

    def fit_cost(self, cost_fn: Callable[[], torch.Tensor], num_data: int) -> SampledModels:
        """``adam_steps`` Adam steps of every member on ``cost_fn`` (the summed per-datapoint
        costs of the members; e.g. the online potential), warm-started; returns the members.
        ``num_data`` is unused (Adam needs no N) but kept for the same call as the BNN's."""
        bar = self.progress_bar(self.config.adam_steps, "ensemble fit")
        self.adam(cost_fn, bar)
        bar.close()
        return self.net.to_sampled([self.net.snapshot()], self.x_scaler, self.y_scaler,
                                   self.config.residual, self.output_clip)
