"""Gaussian policies of docs/method.md §4: a memoryless MLP and a history-based LSTM.

Both share one small interface, so real and simulated rollouts and TRPO never ask which is which:

* ``policy.recurrent``: False for the MLP, True for the LSTM;
* ``policy.initial_state(B)``: None (MLP) or the zero LSTM state ``(h, c)``, each ``[1, B, H]``;
* ``policy.act(obs [B, obs_dim], prev_action [B, act_dim], state, deterministic, generator)
  -> (action [B, act_dim], new_state)``: one step of B environments (no gradient);
* ``policy.distribution(obs [N, T, obs_dim], prev_actions [N, T, act_dim]) -> (mean, log_std)``:
  the Gaussian over whole padded sequences; the LSTM starts from a zero state at t = 0 (the hidden
  state is reset at each episode start) and the graph spans the whole sequence (full BPTT).

The standard deviation is state independent, exp(log_std), initialised to 1.0; ``reset_std()``
sets it back to 1.0 (the original code does so at every outer iteration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

from .checks import check_choice, check_int, is_int, is_number

#: Initial weights of a policy (:attr:`PolicyConfig.policy_init`).
POLICY_INITS = ("xavier", "torch")
POLICY_KINDS = ("mlp", "lstm")
#: The paper's policies (PolicyConfig's defaults, and the policy classes'): an MLP of 2x32 tanh
#: units or an LSTM of 32 units, initial std 1, the original code's (rllab's) initialisers.
MLP_HIDDEN, LSTM_UNITS, INIT_STD, POLICY_INIT = (32, 32), 32, 1.0, "xavier"


@dataclass(frozen=True)
class PolicyConfig:
    """The policy's settings (docs/method.md §4), the ``policy`` node of a run's settings."""

    kind: str = field(default="mlp", metadata={"derived": True})
    """"mlp" or "lstm": set by the method (bnn_lstm: lstm; every other method: mlp)."""
    mlp_hidden: tuple[int, ...] = field(default=MLP_HIDDEN, metadata={"policy": "mlp"})
    """MLP policy: tanh hidden widths of the mean network. Paper: 2x32."""
    lstm_units: int = field(default=LSTM_UNITS, metadata={"policy": "lstm"})
    """LSTM policy: units of its one LSTM layer on [s_t, a_{t-1}]. Paper: 32."""
    init_std: float = INIT_STD
    """Initial action std (state-independent, learned); model-based methods reset it to this at
    every outer iteration, as the original code does. Paper: 1."""
    policy_init: str = POLICY_INIT
    """Initial weights: "xavier" (the original code's rllab initialisers: Glorot-uniform
    weights and zero biases; the LSTM's recurrent weights orthogonal with gain 1.1 and a
    forget-gate bias of 1) or "torch" (PyTorch's default nn.Linear / nn.LSTM initialisation,
    this package before 2026-12-21). Re-initialisation draws them again."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "mlp_hidden", tuple(self.mlp_hidden))
        check_choice("policy kind", self.kind, POLICY_KINDS)
        if not self.mlp_hidden or not all(is_int(h) and h > 0 for h in self.mlp_hidden):
            raise ValueError(f"mlp_hidden must be positive ints, got {self.mlp_hidden!r}")
        check_int("lstm_units", self.lstm_units)
        if not (is_number(self.init_std) and math.isfinite(self.init_std) and self.init_std > 0):
            raise ValueError(f"init_std must be a finite number > 0, got {self.init_std!r}")
        check_choice("policy_init", self.policy_init, POLICY_INITS)

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :func:`make_policy` for this kind."""
        hidden = self.mlp_hidden if self.kind == "mlp" else self.lstm_units
        return {"hidden": hidden, "init_std": self.init_std, "init": self.policy_init}

LSTMState = tuple[Tensor, Tensor]


def gaussian_log_prob(actions: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """log N(a; mean, diag(exp(log_std)²)), summed over actions: ``[..., A] -> [...]``."""
    z = (actions - mean) * torch.exp(-log_std)
    return -0.5 * (z**2).sum(-1) - log_std.sum(-1) - 0.5 * mean.shape[-1] * math.log(2 * math.pi)


def gaussian_kl(mean_old: Tensor, log_std_old: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """KL(old || new) of diagonal Gaussians, summed over actions: ``[..., A] -> [...]``.

    KL = sum_i [ log σ_i − log σ_old,i + (σ_old,i² + (μ_old,i − μ_i)²) / (2 σ_i²) − ½ ].
    """
    var, var_old = torch.exp(2 * log_std), torch.exp(2 * log_std_old)
    kl = log_std - log_std_old + (var_old + (mean_old - mean) ** 2) / (2 * var) - 0.5
    return kl.sum(-1)


def gaussian_entropy(log_std: Tensor) -> Tensor:
    """Entropy of a diagonal Gaussian: sum_i (log σ_i + ½ log(2πe)), ``[..., A] -> [...]``."""
    return log_std.sum(-1) + 0.5 * log_std.shape[-1] * (1.0 + math.log(2 * math.pi))


def masked_mean(x: Tensor, mask: Tensor) -> Tensor:
    """Mean of ``x [N, T]`` over the valid steps of ``mask [N, T]`` (padding never counts)."""
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum()


def mean_kl(old: tuple[Tensor, Tensor], new: tuple[Tensor, Tensor], mask: Tensor) -> Tensor:
    """KL(old || new) averaged over the valid steps; ``old``/``new`` are ``(mean, log_std)``."""
    return masked_mean(gaussian_kl(*old, *new).expand(mask.shape), mask)


def mean_entropy(log_std: Tensor, mask: Tensor) -> Tensor:
    """Policy entropy averaged over the valid steps (constant per step: log-std is global)."""
    return masked_mean(gaussian_entropy(log_std).expand(mask.shape), mask)


@torch.no_grad()
def xavier_linear(layer: nn.Linear) -> None:
    """rllab's dense layer: W ~ U(±√(6 / (fan_in + fan_out))) (Glorot uniform), b = 0."""
    nn.init.xavier_uniform_(layer.weight)
    nn.init.zeros_(layer.bias)


@torch.no_grad()
def xavier_lstm(lstm: nn.LSTM, recurrent_gain: float = 1.1) -> None:
    """rllab's LSTM layer: each gate's input weights Glorot uniform, its recurrent weights
    orthogonal times 1.1, biases 0 but the forget gate's 1.0 (rllab adds a constant forget
    bias of 1 to a zero-initialised one: the same at the start). torch stacks the gates
    (input, forget, cell, output) in ``weight_ih``/``weight_hh`` and has two bias vectors,
    so the forget bias goes into one of them."""
    h = lstm.hidden_size
    for gate in range(4):
        rows = slice(gate * h, (gate + 1) * h)
        nn.init.xavier_uniform_(lstm.weight_ih_l0[rows])
        nn.init.orthogonal_(lstm.weight_hh_l0[rows], gain=recurrent_gain)
    nn.init.zeros_(lstm.bias_ih_l0)
    nn.init.zeros_(lstm.bias_hh_l0)
    lstm.bias_ih_l0[h:2 * h] = 1.0  # the forget gate


def _check_dims(obs_dim: int, act_dim: int) -> None:
    for name, value in (("obs_dim", obs_dim), ("act_dim", act_dim)):
        check_int(name, value)


class _GaussianPolicy(nn.Module):
    """What both policies share: the state-independent log-std, sampling and shape checks."""

    recurrent: bool = False

    def __init__(self, obs_dim: int, act_dim: int, init_std: float) -> None:
        super().__init__()
        _check_dims(obs_dim, act_dim)
        if not init_std > 0:
            raise ValueError(f"init_std must be > 0, got {init_std!r}")
        self.obs_dim, self.act_dim, self.init_std = obs_dim, act_dim, float(init_std)
        self.log_std = nn.Parameter(torch.full((act_dim,), math.log(init_std)))

    def reset_std(self) -> None:
        """Set the standard deviation back to ``init_std`` (1.0; docs/method.md §4)."""
        with torch.no_grad():
            self.log_std.fill_(math.log(self.init_std))

    def _check_step(self, obs: Tensor, prev_action: Tensor) -> None:
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"act: obs must be [B, {self.obs_dim}], got {tuple(obs.shape)}")
        if prev_action.shape != (obs.shape[0], self.act_dim):
            raise ValueError(f"act: prev_action must be [{obs.shape[0]}, {self.act_dim}], "
                             f"got {tuple(prev_action.shape)}")

    def _check_seq(self, obs: Tensor, prev_actions: Tensor) -> None:
        if obs.ndim != 3 or obs.shape[2] != self.obs_dim:
            raise ValueError(f"distribution: obs must be [N, T, {self.obs_dim}], "
                             f"got {tuple(obs.shape)}")
        if prev_actions.shape != (*obs.shape[:2], self.act_dim):
            raise ValueError(f"distribution: prev_actions must be "
                             f"[{obs.shape[0]}, {obs.shape[1]}, {self.act_dim}], "
                             f"got {tuple(prev_actions.shape)}")

    def _sample(self, mean: Tensor, deterministic: bool, generator: torch.Generator | None):
        if deterministic:
            return mean
        # drawn on the CPU (the generator's), then copied to a GPU policy's device (no-op on CPU)
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype).to(mean.device)
        return mean + torch.exp(self.log_std) * noise


class GaussianMLPPolicy(_GaussianPolicy):
    """π(a|s) = N(MLP(s), diag(σ²)): mean = MLP 2x32 tanh on the observation (docs/method.md §4)."""

    recurrent = False

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = MLP_HIDDEN,
                 init_std: float = INIT_STD, init: str = POLICY_INIT) -> None:
        super().__init__(obs_dim, act_dim, init_std)
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.Tanh()]
            width = h
        layers.append(nn.Linear(width, act_dim))
        self.mean_net = nn.Sequential(*layers)
        if check_choice("init", init, POLICY_INITS) == "xavier":
            for layer in self.mean_net[::2]:
                xavier_linear(layer)

    def initial_state(self, batch_size: int) -> None:
        return None

    @torch.no_grad()
    def act(self, obs: Tensor, prev_action: Tensor, state: None = None,
            deterministic: bool = False,
            generator: torch.Generator | None = None) -> tuple[Tensor, None]:
        self._check_step(obs, prev_action)
        return self._sample(self.mean_net(obs), deterministic, generator), None

    def distribution(self, obs: Tensor, prev_actions: Tensor) -> tuple[Tensor, Tensor]:
        self._check_seq(obs, prev_actions)
        return self.mean_net(obs), self.log_std


class GaussianLSTMPolicy(_GaussianPolicy):
    """π(a|h_t, s_t): one LSTM layer (32 units) on [s_t, a_{t-1}], a_{-1} = 0, then a linear head
    to the action mean (docs/method.md §4, the history-based policy of RoMBRL)."""

    recurrent = True

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = LSTM_UNITS,
                 init_std: float = INIT_STD, init: str = POLICY_INIT) -> None:
        super().__init__(obs_dim, act_dim, init_std)
        check_int("hidden", hidden)
        self.hidden = hidden
        self.lstm = nn.LSTM(obs_dim + act_dim, hidden, batch_first=True)
        self.head = nn.Linear(hidden, act_dim)
        if check_choice("init", init, POLICY_INITS) == "xavier":
            xavier_lstm(self.lstm)
            xavier_linear(self.head)

    def initial_state(self, batch_size: int) -> LSTMState:
        zeros = self.head.weight.new_zeros(1, batch_size, self.hidden)
        return zeros, zeros.clone()

    @torch.no_grad()
    def act(self, obs: Tensor, prev_action: Tensor, state: LSTMState | None = None,
            deterministic: bool = False,
            generator: torch.Generator | None = None) -> tuple[Tensor, LSTMState]:
        self._check_step(obs, prev_action)
        state = self.initial_state(obs.shape[0]) if state is None else state
        out, new_state = self.lstm(torch.cat([obs, prev_action], -1).unsqueeze(1), state)
        return self._sample(self.head(out[:, 0]), deterministic, generator), new_state

    def distribution(self, obs: Tensor, prev_actions: Tensor) -> tuple[Tensor, Tensor]:
        self._check_seq(obs, prev_actions)
        out, _ = self.lstm(torch.cat([obs, prev_actions], -1))  # zero state at t = 0
        return self.head(out), self.log_std


Policy = GaussianMLPPolicy | GaussianLSTMPolicy


def make_policy(kind: str, obs_dim: int, act_dim: int, **kwargs) -> Policy:
    """``make_policy("mlp" | "lstm", obs_dim, act_dim)``."""
    kinds = {"mlp": GaussianMLPPolicy, "lstm": GaussianLSTMPolicy}
    check_choice("policy kind", kind, kinds)
    return kinds[kind](obs_dim, act_dim, **kwargs)
