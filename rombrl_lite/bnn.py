"""Bayesian neural network dynamics sampled by scale-adapted SGHMC (docs/method.md §3).

Pieces, top to bottom:

* :class:`MinMaxScaler`: inputs and targets rescaled to [-10, 10] by min-max over all data seen
  (the bounds accumulate over fits).
* :class:`ProbabilisticMLP`: k stacked MLPs (k = 1 for the BNN chain, k = 5 for the ensemble),
  each with a learned per-output log noise variance log Q_d and a log prior variance log λ.
* The negative log posterior (docs/method.md §3), as the per-datapoint cost c = U / N:
  U(θ) = N·mean_B[½ Σ_d ((y − ŷ)²/Q_d + log Q_d)] − log p(θ|λ) − log p(λ) − log p(Q),
  θ ~ N(0, λ) (all weights and biases, one shared λ), Q_d⁻¹ ~ Gamma(a1, b1), λ⁻¹ ~ Gamma(a2, b2).
* :class:`BNN`: ``fit(x, y)`` runs the paper schedule (Adam, SGHMC burn-in, thinned samples) and
  returns a :class:`~rombrl_lite.models.SampledModels`.

Parameterisation of the noise and prior variances: the sampler works on ρ_d = log Q_d and
ℓ = log λ, unconstrained reals. The Gamma priors are on the precisions e^{−ρ}, e^{−ℓ}; moving
them to the log scale includes the Jacobian |d e^{−ρ}/dρ| = e^{−ρ}, so
−log p(ρ) = a·ρ + b·e^{−ρ} (+ const): the chain then samples exactly the stated posterior of
(θ, Q, λ). Constants (log 2π, log Γ(a), a·log b) are dropped: they have no gradient.

For dynamics (``residual=True``) the input is x = [s, a] and the target s' ; the network predicts
the scaled Δ = s' − s (s = x[:, :out_dim]). For plain regression (the toy) it predicts y.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from .checks import check_choice, check_int, check_positive, is_int
from .models import MinMaxScaler, SampledModels, check_activation, mlp_forward
from .precision import DEFAULT_DEVICE, FIT_DTYPES, fit_autocast, flush_denormals
from .sghmc import NOISES, check_mdecay
from .sghmc_fused import FusedSGHMC

PRIORS = ("paper", "per_parameter")
MINIBATCHES = ("iid", "contiguous")
BIAS_INITS = ("glorot", "zero")
#: The original code's start of the dynamics networks (ModelConfig's defaults): Glorot biases and
#: λ = 5, the rate of λ's prior.
BIAS_INIT, LAMBDA_INIT = "glorot", 5.0


# ---------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ModelConfig:
    """Network, prior and Adam settings shared by the BNN and the ensemble (docs/method.md §3).

    Every field is also a flat run option (``--option hidden=[256,256]``); the paper values are
    the defaults, per-task facts and the profiles' smaller models live in ``config.py``."""

    hidden: tuple[int, ...] = (1024, 1024)
    """Hidden layer widths. Paper: MuJoCo 2x1024, differential drive 2x100, toy 2x50."""
    activation: str = "relu"
    """Hidden activation. Paper: MuJoCo relu; differential drive and toy tanh."""
    residual: bool = field(default=True, metadata={"derived": True})
    """Dynamics: predict Δ = s' − s from [s, a] (paper). False for plain regression (toy); not a
    run option (a run's models are always dynamics)."""
    scaler_range: float = 10.0
    """Inputs and targets are min-max rescaled to [−range, range]. Paper: 10."""
    output_clip: float | None = 100.0
    """Dynamics only: the predicted next state is clipped to ±output_clip in the scaled units of
    the state inputs (so at most (output_clip − range)/(2·range) data ranges beyond the data),
    as the original code clips its scaled predictions to ±100. None: no clipping."""
    prior: str = "per_parameter"
    """"per_parameter" (default): the original code's log weight prior, divided by the number
    of parameters P (with log Q and log λ also under it, a name-matching slip), which all but
    switches it off for 2x1024 networks (named "original_code" before 2026-12-23; stored run
    records are migrated, ``results.RENAMED_VALUES``). "paper": the prior as written. The
    paper's prior collapses a paper-size network: its (P/2)·log λ term, with P ≈ 1.1M weights
    against a few thousand data points, pulls λ down to the mean squared weight, which shrinks
    the weights, which pulls λ further, until the model calls every change noise and predicts
    s' ≈ s (docs/method.md §3; notebook 01 shows it)."""
    bias_init: str = BIAS_INIT
    """Initial biases: "glorot" (the original code's: TF's Glorot initialiser on a bias of width
    m, U(±√(3/m)): ±0.054 for 1024 units) or "zero" (this package before 2026-12-21). The
    weights are Glorot uniform either way."""
    lambda_init: float = LAMBDA_INIT
    """Initial prior variance λ of the weights (the chain starts at log λ = log of this). The
    original code's BNN starts at the rate of λ's prior (5); its ensemble draws it from
    Gamma(1, scale 5), mean 5. 1.0: this package before 2026-12-21."""
    a1: float = 1.0
    """Shape of the Gamma prior on each noise precision Q_d⁻¹. Paper: 1."""
    b1: float = 1.0
    """Rate of the Gamma prior on Q_d⁻¹. Paper: 1."""
    a2: float = 1.0
    """Shape of the Gamma prior on the weight precision λ⁻¹. Paper: 1."""
    b2: float = 5.0
    """Rate of the Gamma prior on λ⁻¹. Paper: 5."""
    adam_lr: float = 1e-3
    """Adam learning rate of the pre-training (BNN) or training (ensemble). Paper: 1e-3."""
    adam_steps: int = 3000
    """Adam iterations per fit. Paper: 3000 (toy ensemble: 10000)."""
    batch_size: int = 100
    """Minibatch size. Paper: 100 (the online update: 100 old + 100 new rows, as the code)."""
    minibatch: str = "iid"
    """"iid": rows drawn uniformly with replacement (default). "contiguous": successive chunks of
    the time-ordered data, as the original code does."""
    fit_dtype: str = "float32"
    """Precision of the training forward and backward passes (Adam and SGHMC): "float32",
    "bfloat16" (bf16 autocast; weights, gradients and optimiser/sampler state stay float32;
    float32 with a warning on CPUs without native bf16) or "auto" (bfloat16 where the CPU has
    bf16 units, else float32; the paper profile's default). Not in the paper: a speed option
    (rombrl_lite.precision; its effect on the posterior is measured in environment.md)."""
    flush_denormal: bool = False
    """Flush denormal floats (below 1.2e-38) to zero during the fit (the CPU's FTZ/DAZ modes).
    Gradients and optimiser state that decay into that range make every product and update
    that touches them several times slower on x86 (a paper-size fit measured 5x slower); as
    zeros they change nothing a float32 sum can see. The paper profile's default; smoke and
    quick keep it off, as their committed runs were made. Not in the paper."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden", tuple(self.hidden))
        if not self.hidden or any(not is_int(h) or h < 1 for h in self.hidden):
            raise ValueError(f"hidden must be positive ints, got {self.hidden!r}")
        check_activation(self.activation)
        check_choice("prior", self.prior, PRIORS)
        check_choice("minibatch", self.minibatch, MINIBATCHES)
        check_choice("bias_init", self.bias_init, BIAS_INITS)
        check_choice("fit_dtype", self.fit_dtype, FIT_DTYPES)
        for name in ("scaler_range", "a1", "b1", "a2", "b2", "adam_lr", "lambda_init"):
            check_positive(name, getattr(self, name))
        if self.output_clip is not None:
            check_positive("output_clip", self.output_clip)
        check_int("adam_steps", self.adam_steps, 0)
        check_int("batch_size", self.batch_size, 1)


@dataclass(frozen=True)
class BNNConfig(ModelConfig):
    """The BNN's SGHMC schedule on top of :class:`ModelConfig` (docs/method.md §3, appendix)."""

    scale: float = 5.0
    """Temperature-inverse: the chain samples p(θ|D)^scale. Paper: MuJoCo 5, Ant 25, toy 3,
    differential drive 1 (the paper's table calls it "step-size ε")."""
    sghmc_lr: float = 2e-3
    """ε, the SGHMC step size. Paper: 2e-3 (Hopper 1e-3); toy notebook 4e-3."""
    mdecay: float = 0.05
    """m, the SGHMC momentum decay (friction), in (0, 1). Paper/pysgmcmc: 0.05. Rarely worth
    touching."""
    grad_clip: float | None = None
    """Clip each SGHMC gradient element to ±grad_clip. The original code clips to ±10; the paper
    does not mention it. Default: off (None)."""
    burn_in: int = 3000
    """SGHMC burn-in (M⁻¹ adaptation) steps per fit. Paper: 3000 (toy 10000)."""
    thinning: int = 200
    """Keep one sample every ``thinning`` steps after burn-in. Paper: 200."""
    num_samples: int = 20
    """k, the number of posterior samples kept per fit. Paper: 20."""
    sghmc_noise: str = "torch"
    """Where SGHMC's Gaussian noise comes from (rombrl_lite.sghmc): "torch" (torch's generator,
    the chain of every run made before 2026-12-21; smoke and quick keep it) or "counter" (a
    counter-based Gaussian, which lets rombrl_lite.sghmc_fused compile the whole step into one
    loop; the paper profile's default). Both are exact N(0, 1) draws; not in the paper."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive("scale", self.scale)
        check_positive("sghmc_lr", self.sghmc_lr)
        check_mdecay(self.mdecay)
        if self.grad_clip is not None:
            check_positive("grad_clip", self.grad_clip)
        check_int("burn_in", self.burn_in, 0)
        check_int("thinning", self.thinning, 1)
        check_int("num_samples", self.num_samples, 1)
        check_choice("sghmc_noise", self.sghmc_noise, NOISES)


# ---------------------------------------------------------------------------------------------
# network and negative log posterior
# ---------------------------------------------------------------------------------------------
class _SumOfSquares(torch.autograd.Function):
    """[k]: Σ θ² over each member's elements, with the gradient 2θ·g in ONE pass (autograd's
    own ``(θ*θ).sum`` writes 2θ·g as θ·g + θ·g, three passes over a 1M-element layer; the
    numbers are the same)."""

    @staticmethod
    def forward(ctx, p: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(p)
        flat = p.flatten(1)
        return (flat * flat).sum(1)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (p,) = ctx.saved_tensors
        return p * (2.0 * grad).view(-1, *([1] * (p.dim() - 1)))


def sum_of_squares(p: torch.Tensor) -> torch.Tensor:
    """[k]: Σ θ² of each member of a stacked parameter [k, ...] (see :class:`_SumOfSquares`)."""
    return _SumOfSquares.apply(p)


class ProbabilisticMLP(nn.Module):
    """k stacked MLPs with learned noise: weights [k, fan_in, fan_out], biases [k, 1, fan_out],
    log_q [k, out] (ρ = log Q), log_lam [k] (ℓ = log λ). Glorot-uniform weights; biases as
    ``bias_init`` says (ModelConfig); log Q = 0, log λ = log ``lambda_init``."""

    def __init__(self, members: int, in_dim: int, out_dim: int, hidden: tuple[int, ...],
                 activation: str, generator: torch.Generator, bias_init: str = BIAS_INIT,
                 lambda_init: float = LAMBDA_INIT) -> None:
        super().__init__()
        sizes = [in_dim, *hidden, out_dim]
        self.activation = check_activation(activation)
        check_choice("bias_init", bias_init, BIAS_INITS)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            bound = math.sqrt(6.0 / (fan_in + fan_out))  # Glorot uniform
            w = (torch.rand(members, fan_in, fan_out, generator=generator) * 2 - 1) * bound
            self.weights.append(nn.Parameter(w))
            b = torch.zeros(members, 1, fan_out)
            if bias_init == "glorot":  # TF's Glorot on a 1-D bias: fan_in = fan_out = m
                b = (torch.rand(members, 1, fan_out, generator=generator) * 2 - 1) * \
                    math.sqrt(3.0 / fan_out)
            self.biases.append(nn.Parameter(b))
        self.log_q = nn.Parameter(torch.zeros(members, out_dim))
        self.log_lam = nn.Parameter(torch.full((members,), math.log(lambda_init)))

    @property
    def members(self) -> int:
        return self.log_q.shape[0]

    def forward(self, xs: torch.Tensor) -> torch.Tensor:
        """Scaled inputs [B, in] or [k, B, in] -> scaled outputs [k, B, out]."""
        return mlp_forward(list(self.weights), list(self.biases), xs, self.activation)

    def row_nll(self, xs: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
        """[k, B]: ½ Σ_d ((y − ŷ)²/Q_d + log Q_d) per row, in scaled units (docs/method.md §3)."""
        err2 = (ys - self(xs)).pow(2)  # [k, B, out]
        log_q = self.log_q[:, None, :]
        return 0.5 * (err2 * torch.exp(-log_q) + log_q).sum(-1)

    def neg_log_likelihood(self, xs: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
        """[k]: the minibatch mean of :meth:`row_nll`, the data term of c = U/N."""
        return self.row_nll(xs, ys).mean(-1)

    def neg_log_prior(self, cfg: ModelConfig) -> torch.Tensor:
        """[k]: −log p(θ|λ) − log p(λ) − log p(Q), up to constants (see module docstring)."""
        lam = self.log_lam
        weight_params = [*self.weights, *self.biases]
        if cfg.prior == "per_parameter":  # the code's name match also catches log Q and log λ
            weight_params += [self.log_q, self.log_lam[:, None]]
        sq = sum(sum_of_squares(p) for p in weight_params)  # [k]: Σθ² per member
        count = sum(p[0].numel() for p in weight_params)
        # −log N(θ; 0, λ) = ½ Σθ²/λ + (P/2) log λ
        weights = 0.5 * sq * torch.exp(-lam) + 0.5 * count * lam
        if cfg.prior == "per_parameter":
            weights = weights / count
        # Gamma(a, b) on a precision e^{−u}, with the log-scale Jacobian: a·u + b·e^{−u}
        noise = (cfg.a1 * self.log_q + cfg.b1 * torch.exp(-self.log_q)).sum(-1)
        hyper = cfg.a2 * lam + cfg.b2 * torch.exp(-lam)
        return weights + noise + hyper

    def cost(self, xs: torch.Tensor, ys: torch.Tensor, num_data: int, cfg: ModelConfig
             ) -> torch.Tensor:
        """[k]: the per-datapoint cost c = U / N of each member (docs/method.md §3)."""
        return self.neg_log_likelihood(xs, ys) + self.neg_log_prior(cfg) / num_data

    def snapshot(self) -> list[torch.Tensor]:
        """CPU copies of [*weights, *biases, log_q] (the order :meth:`to_sampled` expects)."""
        return [p.detach().to("cpu", copy=True) for p in (*self.weights, *self.biases,
                                                          self.log_q)]

    def to_sampled(self, snapshots: list[list[torch.Tensor]], x_scaler: MinMaxScaler,
                   y_scaler: MinMaxScaler, residual: bool,
                   output_clip: float | None = None) -> SampledModels:
        """Stack parameter snapshots (each [members, ...]) along the model axis."""
        stacked = [torch.cat(ps, 0) for ps in zip(*snapshots, strict=True)]
        n = len(self.weights)
        return SampledModels(stacked[:n], stacked[n:2 * n], stacked[2 * n], self.activation,
                             x_scaler, y_scaler, residual, output_clip)


# ---------------------------------------------------------------------------------------------
# shared fitting machinery
# ---------------------------------------------------------------------------------------------
class StackedRegressor:
    """Data handling shared by :class:`BNN` and the ensemble: validation, scaling, minibatches.

    ``members`` networks are trained side by side as one :class:`ProbabilisticMLP`.
    ``progress`` shows a tqdm bar (with ETA) during each fit. ``ignore_inputs``: input columns
    the networks do not see (the input scaler maps them to 0; the residual still adds the whole
    state), e.g. ME-TRPO's dynamics without the centre-of-mass position. ``device``: where the
    network and its training data live during a fit (rombrl_lite.precision); the initial
    weights, the minibatch draws, the state_dict and the returned samples are the CPU's."""

    def __init__(self, in_dim: int, out_dim: int, config: ModelConfig, members: int,
                 seed: int = 0, progress: bool = False, ignore_inputs: tuple[int, ...] = (),
                 device: torch.device | str = DEFAULT_DEVICE) -> None:
        check_int("in_dim", in_dim, 1)
        check_int("out_dim", out_dim, 1)
        check_int("members", members, 1)
        if config.residual and out_dim > in_dim:
            raise ValueError(f"residual dynamics need in_dim >= out_dim (x = [s, a]), got "
                             f"in_dim={in_dim}, out_dim={out_dim}")
        self.in_dim, self.out_dim, self.config, self.progress = in_dim, out_dim, config, progress
        self.generator = torch.Generator().manual_seed(seed)
        self.device = torch.device(device)
        self.net = ProbabilisticMLP(members, in_dim, out_dim, config.hidden, config.activation,
                                    self.generator, config.bias_init, config.lambda_init
                                    ).to(self.device)
        self.x_scaler = MinMaxScaler(in_dim, config.scaler_range, ignore_inputs)
        self.y_scaler = MinMaxScaler(out_dim, config.scaler_range)
        self._cursor = torch.zeros(members, dtype=torch.long)

    def state_dict(self) -> dict:
        """Everything a warm-started fit depends on (for checkpoints): the network (the chain's
        position), the scaler bounds and the generator. Adam and SGHMC states (and the
        contiguous-minibatch cursor) are rebuilt at every fit, so they are not part of it."""
        return {"net": {k: v.to("cpu", copy=True) for k, v in self.net.state_dict().items()},
                "x_bounds": (self.x_scaler.low.clone(), self.x_scaler.high.clone()),
                "y_bounds": (self.y_scaler.low.clone(), self.y_scaler.high.clone()),
                "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.x_scaler.low, self.x_scaler.high = (t.clone() for t in state["x_bounds"])
        self.y_scaler.low, self.y_scaler.high = (t.clone() for t in state["y_bounds"])
        self.generator.set_state(state["generator"])

    def widen_and_scale(self, x, y) -> tuple[torch.Tensor, torch.Tensor]:
        """Check (x, y), widen the scalers' bounds with them and return the scaled inputs and
        targets (targets: Δ = y − x[:, :out] for dynamics, y otherwise)."""
        x, y = as_2d("x", x, self.in_dim), as_2d("y", y, self.out_dim)
        if x.shape[0] != y.shape[0]:
            raise ValueError(f"x and y need the same number of rows, got {x.shape[0]} and "
                             f"{y.shape[0]}")
        target = y - x[:, : self.out_dim] if self.config.residual else y
        self.x_scaler.update(x)
        self.y_scaler.update(target)
        self._cursor = torch.randint(x.shape[0], (self.net.members,), generator=self.generator)
        return (self.x_scaler.transform(x).to(self.device),
                self.y_scaler.transform(target).to(self.device))

    def minibatch(self, n: int) -> torch.Tensor:
        """[members, B] row indices: i.i.d. uniform, or the next contiguous chunk per member."""
        b, k = self.config.batch_size, self.net.members
        if self.config.minibatch == "iid":
            return torch.randint(n, (k, b), generator=self.generator)
        idx = (self._cursor[:, None] + torch.arange(b)) % n
        self._cursor = (self._cursor + b) % n
        return idx

    def batch_cost(self, xs: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
        """Sum over members of c = U/N on a fresh minibatch (members' gradients are separate)."""
        idx = self.minibatch(xs.shape[0]).to(xs.device)  # drawn on the CPU, as a CPU run
        return self.net.cost(xs[idx], ys[idx], xs.shape[0], self.config).sum()

    def adam(self, cost_fn: Callable[[], torch.Tensor], bar: tqdm) -> None:
        """``adam_steps`` Adam steps on ``cost_fn`` (a fresh Adam state per fit)."""
        with flush_denormals(self.config.flush_denormal):
            self._adam(cost_fn, bar)

    def _adam(self, cost_fn: Callable[[], torch.Tensor], bar: tqdm) -> None:
        opt = torch.optim.Adam(self.net.parameters(), lr=self.config.adam_lr)
        for step in range(self.config.adam_steps):
            opt.zero_grad(set_to_none=True)
            with fit_autocast(self.config.fit_dtype, self.device):
                loss = cost_fn()
            _check_finite(loss, "Adam", step, f"adam_lr={self.config.adam_lr}")
            loss.backward()
            opt.step()
            _tick(bar, "adam", loss)

    @property
    def output_clip(self) -> float | None:
        """The prediction clip of the returned models (dynamics only)."""
        return self.config.output_clip if self.config.residual else None

    def progress_bar(self, total: int, desc: str) -> tqdm:
        return tqdm(total=total, desc=desc, disable=not self.progress, leave=False)


def _check_finite(loss: torch.Tensor, phase: str, step: int, step_size: str) -> None:
    """Stop a diverging fit at once, naming the phase and the step size to lower."""
    if not torch.isfinite(loss):
        raise FloatingPointError(f"{phase} diverged at step {step} (cost {loss.item()}); "
                                 f"lower the step size {step_size}")


def _tick(bar: tqdm, phase: str, loss: torch.Tensor) -> None:
    bar.update(1)
    if not bar.disable and bar.n % 100 == 0:
        bar.set_postfix(phase=phase, cost=f"{float(loss):.3f}")


def as_2d(name: str, value, dim: int) -> torch.Tensor:
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(value)
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor or numpy array, got "
                        f"{type(value).__name__}")
    if value.dim() != 2 or value.shape[1] != dim:
        raise ValueError(f"{name} must have shape [N, {dim}], got {tuple(value.shape)}")
    if value.shape[0] == 0:
        raise ValueError(f"{name} is empty: need at least one row")
    value = value.float()
    if not torch.isfinite(value).all():
        raise ValueError(f"{name} contains NaN or inf")
    return value


# ---------------------------------------------------------------------------------------------
# the BNN
# ---------------------------------------------------------------------------------------------
class BNN(StackedRegressor):
    """BNN dynamics (or regressor) whose posterior is sampled by scale-adapted SGHMC.

    ``fit(x, y)`` runs the paper's schedule (docs/method.md §3): Adam ``adam_steps`` → SGHMC burn-in
    ``burn_in`` → one sample every ``thinning`` steps until ``num_samples`` are held. The chain
    is warm-started from the current weights at each fit (the scalers keep widening).
    ``fit_cost(cost_fn, num_data)`` runs the same schedule on any per-datapoint cost, e.g. the
    online potential of docs/method.md §5.
    """

    def __init__(self, in_dim: int, out_dim: int, config: BNNConfig | None = None,
                 seed: int = 0, progress: bool = False, ignore_inputs: tuple[int, ...] = (),
                 device: torch.device | str = DEFAULT_DEVICE) -> None:
        super().__init__(in_dim, out_dim, config or BNNConfig(), members=1, seed=seed,
                         progress=progress, ignore_inputs=ignore_inputs, device=device)

    def fit(self, x, y) -> SampledModels:
        """x: [N, in] (dynamics: [s, a]); y: [N, out] (dynamics: s'). Returns k samples."""
        xs, ys = self.widen_and_scale(x, y)
        return self.fit_cost(lambda: self.batch_cost(xs, ys), xs.shape[0])

    def fit_cost(self, cost_fn: Callable[[], torch.Tensor], num_data: int) -> SampledModels:
        """Adam pre-training, SGHMC burn-in and thinned sampling on ``cost_fn`` (c = U/N)."""
        cfg: BNNConfig = self.config
        check_int("num_data", num_data)
        steps = cfg.burn_in + cfg.thinning * cfg.num_samples
        bar = self.progress_bar(cfg.adam_steps + steps, "BNN fit")
        self.adam(cost_fn, bar)
        with flush_denormals(cfg.flush_denormal):
            samples = self._sample(cost_fn, num_data, steps, bar)
        bar.close()
        return self.net.to_sampled(samples, self.x_scaler, self.y_scaler, cfg.residual,
                                   self.output_clip)

    def _sample(self, cost_fn: Callable[[], torch.Tensor], num_data: int, steps: int, bar: tqdm
                ) -> list[list[torch.Tensor]]:
        """SGHMC burn-in, then one snapshot every ``thinning`` steps."""
        cfg: BNNConfig = self.config
        sampler = FusedSGHMC(self.net.parameters(), num_data, lr=cfg.sghmc_lr, mdecay=cfg.mdecay,
                             scale=cfg.scale, burn_in=cfg.burn_in, grad_clip=cfg.grad_clip,
                             generator=self.generator, noise=cfg.sghmc_noise)
        samples = []
        for t in range(1, steps + 1):
            sampler.zero_grad(set_to_none=True)
            with fit_autocast(cfg.fit_dtype, self.device):
                loss = cost_fn()
            _check_finite(loss, "SGHMC", t, f"sghmc_lr={cfg.sghmc_lr}")
            loss.backward()
            sampler.step()
            _tick(bar, "burn-in" if sampler.adapting else "sample", loss)
            if t > cfg.burn_in and (t - cfg.burn_in) % cfg.thinning == 0:
                samples.append(self.net.snapshot())
        return samples
