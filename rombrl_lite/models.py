"""k sampled dynamics models held as ONE stacked network, with one batched forward; and their
calibration: how far their spread matches their errors on held-out real data.

The BNN's posterior samples and the ensemble's members are the same object here: k parameter
sets of one MLP, stacked along a leading model axis (``weights[l]: [k, fan_in, fan_out]``,
``biases[l]: [k, 1, fan_out]``, ``log_q: [k, out]``). A forward for all k models is one
``torch.baddbmm`` per layer: no Python loop over models. Predictions come back in original units:
inputs are min-max scaled to [-10, 10], the network's output is un-scaled and, for dynamics
(``residual=True``), added to the state: s' = s + Δ (docs/method.md §3).

Per-row model choice (root sampling: each simulated trajectory keeps its own model) is done by
placing every row in its model's slot of a padded [k, max_count, in] block (rows in their
original order within a model), one batched forward and one gather back. Rows are padded to the
largest group, so the cost is k·max_count rows: balanced assignments (as root sampling gives)
waste little. The placement (:class:`RowGroups`) depends only on the model index, so a rollout
whose trajectories keep their model computes it once (``row_groups``) for all its steps.

Calibration (:func:`calibration_metrics`): how well a dynamics posterior knows what it does not
know, measured on held-out real data.

Root sampling only adds robustness if the k sampled models disagree where they are wrong. These
functions compare, on held-out real episodes the models never trained on:

* **one-step explained variance** per output dimension of the k-model mean prediction of the
  state change Δ = s' − s:  EV_d = 1 − Var(Δ_d − Δ̂_d) / Var(Δ_d)  (1: perfect, 0: no better
  than predicting the mean change);
* **H-step error** from true states with the recorded actions: every model is propagated H
  steps on its own (root sampling's fixed model) and the mean of the k predicted states is
  compared with the true state, as the unexplained fraction of the H-step change's variance,
  averaged over dimensions (``err_h1`` = mean_d (1 − EV_d));
* **spread / error**: the RMS spread of the k predictions (their std across models) divided by
  the RMS error of their mean, both per dimension in units of the H-step change's std. About 1:
  the spread is as large as the error (calibrated); far below 1: the posterior is
  over-confident and the samples agree on their mistakes.

:func:`out_of_range` measures how far simulation wanders from the data: the fraction of states
more than twice the data range's half-width from its centre in some dimension.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import torch

from .checks import check_choice
from .trajectories import Trajectories

ACTIVATIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "relu": torch.relu,
    "tanh": torch.tanh,
}


def check_activation(name: str) -> str:
    return check_choice("activation", name, ACTIVATIONS)


def mlp_forward(
    weights: Sequence[torch.Tensor],
    biases: Sequence[torch.Tensor],
    x: torch.Tensor,
    activation: str,
) -> torch.Tensor:
    """Stacked MLP: ``x`` [B, in] (shared by all models) or [k, B, in] -> [k, B, out]."""
    act = ACTIVATIONS[activation]
    h = x
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        if h.dim() == 2:  # the same rows for every model: broadcast instead of copying k times
            h = torch.baddbmm(b, h.expand(w.shape[0], *h.shape), w)
        else:
            h = torch.baddbmm(b, h, w)
        if i < last:
            h = act(h)
    return h


class MinMaxScaler:
    """Affine map of each column to [−r, r] by the min and max over all data seen so far.

    ``update`` widens the bounds (they accumulate across fits); a column that has been constant
    so far gets span 1 (it maps to −r) instead of dividing by zero.
    """

    def __init__(self, dim: int, value_range: float = 10.0, ignore: tuple[int, ...] = ()) -> None:
        self.range = value_range
        self.low = torch.full((dim,), math.inf)
        self.high = torch.full((dim,), -math.inf)
        self.ignore = tuple(int(i) for i in ignore)
        if any(not 0 <= i < dim for i in self.ignore):
            raise ValueError(f"MinMaxScaler: ignore {self.ignore} names columns outside "
                             f"0..{dim - 1}")
        #: columns ``transform`` sets to 0 (the centre of the range): a network reading the
        #: scaled inputs cannot see them (ME-TRPO's dynamics inputs without x, y)
        self._keep = None
        if self.ignore:
            self._keep = torch.ones(dim)
            self._keep[list(self.ignore)] = 0.0

    @property
    def fitted(self) -> bool:
        return bool(torch.isfinite(self.low).all())

    def update(self, x: torch.Tensor) -> MinMaxScaler:
        self.low = torch.minimum(self.low, x.detach().amin(0).float())
        self.high = torch.maximum(self.high, x.detach().amax(0).float())
        return self

    def factor(self) -> torch.Tensor:
        """d(scaled)/d(original) per dimension: 2·range / (high − low).

        Kept until ``low`` or ``high`` is replaced (``update`` and loading make new tensors)."""
        cached = getattr(self, "_factor", None)
        if cached is not None and cached[0] is self.low and cached[1] is self.high:
            return cached[2]
        if not self.fitted:
            raise ValueError("MinMaxScaler: no data seen yet (call update first)")
        span = self.high - self.low
        factor = 2 * self.range / torch.where(span > 0, span, torch.ones_like(span))
        self._factor = (self.low, self.high, factor)
        return factor

    def transform(self, x: torch.Tensor) -> torch.Tensor:
        z = (x - self.low) * self.factor() - self.range
        return z if self._keep is None else z * self._keep

    def inverse_transform(self, z: torch.Tensor) -> torch.Tensor:
        return (z + self.range) / self.factor() + self.low

    def inverse_scale(self, z: torch.Tensor) -> torch.Tensor:
        """Map a scaled spread (a std) back to original units: no shift."""
        return z / self.factor()

    def copy(self) -> MinMaxScaler:
        return self.to(self.low.device)

    def state_dict(self) -> dict:
        return {"range": self.range, "low": self.low.clone(), "high": self.high.clone(),
                **({"ignore": list(self.ignore)} if self.ignore else {})}

    @classmethod
    def from_state_dict(cls, state: dict) -> MinMaxScaler:
        new = cls(state["low"].numel(), state["range"], tuple(state.get("ignore", ())))
        new.low, new.high = state["low"].clone(), state["high"].clone()
        if new._keep is not None:
            new._keep = new._keep.to(new.low.device)
        return new

    def to(self, device: torch.device | str) -> MinMaxScaler:
        """A copy whose bounds live on ``device``, with the factor (computed here by a CPU
        scaler that has seen data, so a GPU copy never reads its bounds back to check them)."""
        new = MinMaxScaler.from_state_dict({**self.state_dict(), "low": self.low.to(device),
                                            "high": self.high.to(device)})
        if self.low.device.type == "cpu" and self.fitted:
            self.factor()
        cached = getattr(self, "_factor", None)
        if cached is not None and cached[0] is self.low and cached[1] is self.high:
            new._factor = (new.low, new.high, cached[2].to(device, copy=True))
        return new


def _cpu_randn(like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Standard normals shaped as ``like``, drawn on the CPU (by the CPU generator a CPU run
    uses) and copied to ``like``'s device: a no-op copy on the CPU."""
    return torch.randn(like.shape, generator=generator, dtype=like.dtype).to(like.device)


class RowGroups(NamedTuple):
    """Where the rows of a batch go in :meth:`SampledModels.predict`'s padded block.

    Row i, of model m = ``model_index[i]``, is row ``dest[i]`` of the block flattened to
    [k·width, in]: m·width + (the number of earlier rows of model m)."""

    dest: torch.Tensor
    """[B] long, each row's place in the flattened block."""
    width: int
    """max_count: the rows of the most used model (the block is [k, width, in])."""


class SampledModels:
    """k stacked parameter sets of one MLP: the dynamics posterior samples (or ensemble members).

    Args:
        weights: per layer, [k, fan_in, fan_out].
        biases: per layer, [k, 1, fan_out].
        log_q: [k, out], the learned log noise variance per output (in scaled target units).
        activation: hidden activation name ("relu", "tanh").
        x_scaler, y_scaler: the min-max scalers of inputs and targets (copies are kept).
        residual: True for dynamics: targets are Δ = s' − s with s = x[:, :out], and the
            prediction is s + Δ.
        output_clip: dynamics only: the predicted next state is clipped to ±output_clip in the
            scaled units of the state inputs (``x_scaler``'s first ``out`` columns), as the
            original code clips its scaled predictions to ±100; None: no clipping.
    """

    def __init__(
        self,
        weights: Sequence[torch.Tensor],
        biases: Sequence[torch.Tensor],
        log_q: torch.Tensor,
        activation: str,
        x_scaler: MinMaxScaler,
        y_scaler: MinMaxScaler,
        residual: bool,
        output_clip: float | None = None,
    ) -> None:
        if len(weights) == 0 or len(weights) != len(biases):
            raise ValueError("SampledModels: need one bias per weight and at least one layer")
        k = weights[0].shape[0]
        for w, b in zip(weights, biases, strict=True):
            if w.dim() != 3 or b.shape != (k, 1, w.shape[2]) or w.shape[0] != k:
                raise ValueError(
                    f"SampledModels: bad layer shapes weight {tuple(w.shape)}, bias "
                    f"{tuple(b.shape)}; want [k, in, out] and [k, 1, out] with k={k}"
                )
        out = weights[-1].shape[2]
        if log_q.shape != (k, out):
            raise ValueError(f"SampledModels: log_q must be [{k}, {out}], got {tuple(log_q.shape)}")
        self.weights = [w.detach() for w in weights]
        self.biases = [b.detach() for b in biases]
        self.log_q = log_q.detach()
        self.activation = check_activation(activation)
        self.x_scaler = x_scaler.copy()
        self.y_scaler = y_scaler.copy()
        self.residual = residual
        if residual and out > self.in_dim:
            raise ValueError(f"SampledModels: residual needs in_dim >= out_dim, got "
                             f"{self.in_dim} < {out}")
        if output_clip is not None and not residual:
            raise ValueError("SampledModels: output_clip applies to residual dynamics only")
        self.output_clip = None if output_clip is None else float(output_clip)

    # ---- sizes -----------------------------------------------------------------------------
    def __len__(self) -> int:
        return self.weights[0].shape[0]

    @property
    def in_dim(self) -> int:
        return self.weights[0].shape[1]

    @property
    def out_dim(self) -> int:
        return self.weights[-1].shape[2]

    @property
    def dtype(self) -> torch.dtype:
        return self.weights[0].dtype

    # ---- conversions -------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return self.weights[0].device

    def to(self, dtype: torch.dtype, out_major: bool = False,
           device: torch.device | str | None = None) -> SampledModels:
        """A copy whose network weights are in ``dtype`` (e.g. torch.bfloat16 for faster
        rollouts); scaling, the residual and the returned predictions stay in float32.
        ``device``: the copy's weights and scalers live there (the ``device`` setting;
        default: where they are).

        ``out_major``: each weight [k, in, out] is stored as the transposed view of a
        contiguous [k, out, in] tensor. The weights are the same, and the products are up to
        rounding (the CPU's kernel may sum in another order), but the stacked product of a few
        rows per model (the TRPO batch: ~8) reads the weights 1.3-1.7x faster in that layout
        on CPU (``python -m benchmarks --only iteration``); with hundreds of rows per model
        (the policy scoring) it is no faster."""
        device = self.device if device is None else torch.device(device)

        def convert(w: torch.Tensor) -> torch.Tensor:
            w = w.to(device, dtype)
            return w.transpose(1, 2).contiguous().transpose(1, 2) if out_major else w

        return SampledModels([convert(w) for w in self.weights],
                             [b.to(device, dtype) for b in self.biases], self.log_q.to(device),
                             self.activation, self.x_scaler.to(device),
                             self.y_scaler.to(device), self.residual, self.output_clip)

    def subset(self, index: Sequence[int] | torch.Tensor) -> SampledModels:
        """The models ``index`` (e.g. ``range(5)``: the first five samples)."""
        idx = torch.as_tensor(index, dtype=torch.long)
        if idx.numel() == 0 or idx.min() < 0 or idx.max() >= len(self):
            raise ValueError(f"subset: indices must be in [0, {len(self)}), got {idx.tolist()}")
        return SampledModels([w[idx] for w in self.weights], [b[idx] for b in self.biases],
                             self.log_q[idx], self.activation, self.x_scaler, self.y_scaler,
                             self.residual, self.output_clip)

    def state_dict(self) -> dict:
        """Tensors, strings and bools only: loads with ``torch.load(..., weights_only=True)``."""
        return {"weights": [w.clone() for w in self.weights],
                "biases": [b.clone() for b in self.biases], "log_q": self.log_q.clone(),
                "activation": self.activation, "residual": self.residual,
                "output_clip": self.output_clip,
                "x_scaler": self.x_scaler.state_dict(), "y_scaler": self.y_scaler.state_dict()}

    @classmethod
    def from_state_dict(cls, state: dict) -> SampledModels:
        return cls(state["weights"], state["biases"], state["log_q"], state["activation"],
                   MinMaxScaler.from_state_dict(state["x_scaler"]),
                   MinMaxScaler.from_state_dict(state["y_scaler"]), state["residual"],
                   state.get("output_clip"))

    # ---- predictions -------------------------------------------------------------------------
    def _check_x(self, x: torch.Tensor) -> torch.Tensor:
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"x must be a torch.Tensor, got {type(x).__name__}")
        if x.dim() != 2 or x.shape[1] != self.in_dim:
            raise ValueError(f"x must be [B, {self.in_dim}], got {tuple(x.shape)}")
        return x

    def _finish(self, x: torch.Tensor, out_scaled: torch.Tensor) -> torch.Tensor:
        """Scaled network output -> original units (plus the state for residual dynamics), the
        next state clipped to ±output_clip in the state inputs' scaled units."""
        y = self.y_scaler.inverse_transform(out_scaled.to(x.dtype))
        if not self.residual:
            return y
        s_next = y + x[..., : self.out_dim]
        if self.output_clip is None:
            return s_next
        low, high = self.state_bounds(self.output_clip)
        return torch.clamp(s_next, low, high)

    def state_bounds(self, scaled: float) -> tuple[torch.Tensor, torch.Tensor]:
        """[out] low and high: the states that the input scaler maps to −scaled and +scaled
        (e.g. ``scaled=20``: twice the data range's half-width from its centre)."""
        full = self.x_scaler.factor()  # the same tensor until the scaler's bounds change
        cached = getattr(self, "_bounds", None)
        if cached is not None and cached[0] == scaled and cached[1] is full:
            return cached[2]
        d = self.out_dim
        factor, low = full[:d], self.x_scaler.low[:d]
        r = self.x_scaler.range
        bounds = (-scaled + r) / factor + low, (scaled + r) / factor + low
        self._bounds = (scaled, full, bounds)
        return bounds

    def noise_std(self) -> torch.Tensor:
        """[k, out]: each model's learned noise std sqrt(Q) in original target units."""
        return self.y_scaler.inverse_scale(self.log_q.mul(0.5).exp())

    def predict_all(self, x: torch.Tensor, sample_noise: bool = False,
                    generator: torch.Generator | None = None) -> torch.Tensor:
        """[B, in] -> [k, B, out]: every model's prediction of every row (one batched forward).

        ``sample_noise=True`` adds each model's learned Gaussian noise N(0, Q); rollouts use the
        mean prediction (``False``, the original code's behaviour, docs/method.md §3)."""
        x = self._check_x(x)
        xs = self.x_scaler.transform(x).to(self.dtype)
        y = self._finish(x, mlp_forward(self.weights, self.biases, xs, self.activation))
        if sample_noise:
            std = self.noise_std().to(y.dtype)[:, None, :]
            y = y + std * _cpu_randn(y, generator)
        return y

    def mean_std(self, x: torch.Tensor, include_noise: bool = False
                 ) -> tuple[torch.Tensor, torch.Tensor]:
        """Predictive mean and std [B, out] over the k models.

        The std is the across-model spread of the mean predictions; with ``include_noise`` the
        learned noise is added: Var = Var_k[μ_k] + E_k[Q_k] (law of total variance)."""
        preds = self.predict_all(x)
        mean = preds.mean(0)
        var = preds.var(0, unbiased=False)
        if include_noise:
            var = var + self.noise_std().pow(2).mean(0)
        return mean, var.sqrt()

    def row_groups(self, model_index: torch.Tensor) -> RowGroups:
        """Check ``model_index`` [B] (integers in [0, k)) and place its rows in the padded
        block (:class:`RowGroups`); pass it to :meth:`predict` to skip both next time."""
        k = len(self)
        if (not isinstance(model_index, torch.Tensor) or model_index.dim() != 1
                or model_index.is_floating_point() or model_index.dtype == torch.bool):
            raise ValueError(f"model_index must be an integer tensor of shape [B], got "
                             f"{getattr(model_index, 'dtype', model_index)!r} "
                             f"{tuple(getattr(model_index, 'shape', ()))}")
        if model_index.numel() and (model_index.min() < 0 or model_index.max() >= k):
            raise ValueError(f"model_index must lie in [0, {k}), got range "
                             f"[{int(model_index.min())}, {int(model_index.max())}]")
        idx = model_index.long()
        order = torch.argsort(idx, stable=True)
        sorted_idx = idx[order]
        counts = torch.bincount(idx, minlength=k)
        starts = torch.cumsum(counts, 0) - counts
        width = int(counts.max()) if idx.numel() else 0
        slot = torch.arange(idx.numel(), device=idx.device) - starts[sorted_idx]  # in its block
        dest = torch.empty_like(idx)
        dest[order] = sorted_idx * width + slot
        return RowGroups(dest, width)

    def predict(self, x: torch.Tensor, model_index: torch.Tensor, sample_noise: bool = False,
                generator: torch.Generator | None = None,
                groups: RowGroups | None = None) -> torch.Tensor:
        """[B, in] with ``model_index`` [B] -> [B, out]: row i predicted by model model_index[i].

        One batched forward: each row is copied to its model's slot of a padded
        [k, max_count, in] block, the block goes through all k models at once and each row's
        output is gathered back. ``groups``: ``row_groups(model_index)``, computed earlier."""
        x = self._check_x(x)
        if (not isinstance(model_index, torch.Tensor) or model_index.shape != (x.shape[0],)):
            raise ValueError(f"model_index must be an integer tensor of shape [{x.shape[0]}], "
                             f"got {getattr(model_index, 'shape', model_index)!r}")
        groups = self.row_groups(model_index) if groups is None else groups
        xs = self.x_scaler.transform(x).to(self.dtype)
        block = xs.new_zeros(len(self) * groups.width, self.in_dim)
        block[groups.dest] = xs
        out_block = mlp_forward(self.weights, self.biases, block.view(len(self), groups.width, -1),
                                self.activation)
        y = self._finish(x, out_block.view(-1, self.out_dim)[groups.dest])
        if sample_noise:
            std = self.noise_std().to(y.dtype)[model_index.long()]
            y = y + std * _cpu_randn(y, generator)
        return y

    # ---- metrics -----------------------------------------------------------------------------
    def log_likelihood(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """[k, B]: log N(y; μ_k(x), Q_k) of each row under each model, in original units."""
        mu = self.predict_all(x)
        if y.shape != mu.shape[1:]:
            raise ValueError(f"y must be {tuple(mu.shape[1:])}, got {tuple(y.shape)}")
        std = self.noise_std()[:, None, :]
        return (-0.5 * ((y - mu) / std).pow(2) - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)

    def nll(self, x: torch.Tensor, y: torch.Tensor) -> float:
        """Mean negative log predictive density of the rows (x, y), in original units.

        The predictive is the equal-weight mixture of the k Gaussians N(μ_k(x), Q_k):
        −log (1/k) Σ_k Π_d N(y_d; μ_kd, Q_kd), averaged over rows (docs/method.md §3 likelihood)."""
        with torch.no_grad():
            mix = torch.logsumexp(self.log_likelihood(x, y), 0) - math.log(len(self))
            return float(-mix.mean())

    def mse(self, x: torch.Tensor, y: torch.Tensor) -> float:
        """Mean squared error of the k-model mean prediction, averaged over rows and outputs."""
        with torch.no_grad():
            mean, _ = self.mean_std(x)
            if y.shape != mean.shape:
                raise ValueError(f"y must be {tuple(mean.shape)}, got {tuple(y.shape)}")
            return float((mean - y).pow(2).mean())


# ---- calibration on held-out real data ----------------------------------------------------------
HORIZONS = (1, 10, 30)


def _check_calibration(models: SampledModels, batch: Trajectories) -> None:
    if not isinstance(models, SampledModels) or not models.residual:
        raise TypeError("calibration: models must be residual dynamics SampledModels")
    if batch.next_obs is None:
        raise ValueError("calibration: the held-out batch needs next_obs")
    d, a = batch.obs.shape[-1], batch.actions.shape[-1]
    if (models.in_dim, models.out_dim) != (d + a, d):
        raise ValueError(f"calibration: models map [{models.in_dim}] -> [{models.out_dim}], the "
                         f"batch has obs {d} and actions {a}")


@torch.no_grad()
def explained_variance(models: SampledModels, batch: Trajectories) -> torch.Tensor:
    """[out]: one-step explained variance of Δ per output dimension (NaN where Δ is constant)."""
    _check_calibration(models, batch)
    flat = batch.flatten()
    x = torch.cat([flat["obs"], flat["actions"]], 1)
    delta = flat["next_obs"] - flat["obs"]
    pred = models.mean_std(x)[0] - flat["obs"]
    var = delta.var(0, unbiased=False)
    ev = 1 - (delta - pred).var(0, unbiased=False) / var
    return torch.where(var > 0, ev, torch.full_like(ev, math.nan))


@torch.no_grad()
def h_step(models: SampledModels, batch: Trajectories, horizon: int, stride: int = 10
           ) -> tuple[float, float]:
    """(error, spread / error) of ``horizon``-step predictions from true states with the
    recorded actions, every ``stride`` steps of every held-out episode (see the module text).
    NaN when no episode is ``horizon`` steps long."""
    _check_calibration(models, batch)
    k = len(models)
    starts = [(i, t) for i, length in enumerate(batch.lengths.tolist())
              for t in range(0, length - horizon + 1, stride)]
    if not starts:
        return math.nan, math.nan
    ep = torch.tensor([i for i, _ in starts])
    t0 = torch.tensor([t for _, t in starts])
    s = batch.obs[ep, t0].repeat_interleave(k, 0)  # row j·k + i: start j under model i
    index = torch.arange(k).repeat(len(starts))
    for h in range(horizon):
        a = batch.actions[ep, t0 + h].repeat_interleave(k, 0)
        s = models.predict(torch.cat([s, a], 1), index)
    pred = s.view(len(starts), k, -1)
    truth = batch.next_obs[ep, t0 + horizon - 1]
    change = truth - batch.obs[ep, t0]
    scale = change.var(0, unbiased=False)
    ok = scale > 0
    if not bool(ok.any()):
        return math.nan, math.nan
    mean = pred.mean(1)
    err2 = ((mean - truth).pow(2).mean(0) / scale)[ok]
    spread2 = (pred.var(1, unbiased=False).mean(0) / scale)[ok]
    error = float(err2.mean())
    ratio = math.sqrt(float(spread2.mean()) / error) if error > 0 else math.nan
    return error, ratio


def calibration_metrics(models: SampledModels, batch: Trajectories,
                        reward_dims: tuple[int, ...] = ()) -> dict[str, float]:
    """The metrics-row columns: ``ev1_mean``, ``ev1_min``, ``ev1_reward`` (the mean over the
    observation dimensions the reward reads), ``ev1_d<i>``, and ``err_h<H>``, ``spread_ratio_h<H>``
    for H in :data:`HORIZONS`."""
    ev = explained_variance(models, batch)
    out = {"ev1_mean": float(ev.nanmean()), "ev1_min": float(ev[~ev.isnan()].min())
           if bool((~ev.isnan()).any()) else math.nan,
           "ev1_reward": float(ev[list(reward_dims)].nanmean()) if reward_dims else math.nan}
    out |= {f"ev1_d{i}": float(v) for i, v in enumerate(ev.tolist())}
    for horizon in HORIZONS:
        out[f"err_h{horizon}"], out[f"spread_ratio_h{horizon}"] = h_step(models, batch, horizon)
    return out


@torch.no_grad()
def out_of_range(models: SampledModels, states: torch.Tensor, scaled: float = 20.0) -> float:
    """Fraction of ``states`` [n, obs] outside [−scaled, scaled] in some dimension, in the input
    scaler's units (the data seen so far span [−10, 10]): 20 = farther than twice the data
    range's half-width from its centre."""
    return out_of_range_fractions(models, states, scaled)[0]


@torch.no_grad()
def out_of_range_fractions(models: SampledModels, states: torch.Tensor, scaled: float = 20.0
                           ) -> tuple[float, torch.Tensor]:
    """:func:`out_of_range` and, [obs], the same fraction per state coordinate (which
    coordinate the policy search leaves the data in), from one comparison; NaN when there are
    no states."""
    if states.numel() == 0:
        return math.nan, torch.full((states.shape[-1],), math.nan)
    low, high = models.state_bounds(scaled)
    outside = (states < low) | (states > high)
    return float(outside.any(-1).float().mean()), outside.float().mean(0)
