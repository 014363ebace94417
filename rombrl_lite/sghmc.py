"""Scale-adapted stochastic gradient Hamiltonian Monte Carlo (Springenberg et al., 2016).

The sampler of docs/method.md §3 ("Scale-adapted SGHMC"), as in pysgmcmc, written as a
``torch.optim.Optimizer`` so it samples ANY differentiable potential: call ``loss.backward()`` on
the per-datapoint cost ``c(θ) = U(θ) / N`` and then ``step()``, exactly like an optimiser.

Per parameter element, with step size ε, momentum decay m, state τ, ḡ, v̂ (start at 1) and
velocity v (starts at 0), g being the minibatch gradient of c:

* burn-in (adaptation):  r = 1/(τ+1);  τ <- τ − ḡ²τ/v̂ + 1;  ḡ <- (1−r)ḡ + r g;
  v̂ <- (1−r)v̂ + r g²;  M⁻¹ = 1/sqrt(v̂).  After burn-in M⁻¹ is frozen.
* noise:  σ² = max(2 ε_s² m M⁻¹ − ε_s⁴, 1e-16),  ε_s = ε / sqrt(scale·N);
* dynamics:  v <- v − ε² M⁻¹ g − m v + σ·ξ,  ξ ~ N(0, 1);  θ <- θ + v.

Since ε² g = ε_s² ∇(scale·U), the chain targets exp(−scale·U), the tempered posterior
p(θ|D)^scale. This module is the whole sampler, written to be read: every step is a handful of
``torch._foreach_*`` calls over the parameter list.

Where ξ comes from (``noise``):

* ``"torch"``: torch's generator (mt19937), one ``normal_`` per parameter group: the chain of
  every run made before the counter noise existed (``tests/test_sghmc_identity.py`` holds it
  bit-identical to the first implementation).
* ``"counter"``: :func:`counter_normal`, a Gaussian computed from (a key, the element's index) by
  an integer hash and Box-Muller, with one key per step and tensor drawn from the generator.
  The numbers do not depend on the order they are computed in, so
  :mod:`rombrl_lite.sghmc_fused` computes the same step as ONE compiled loop over the elements,
  noise included (a few times faster on a 1M-parameter network); ``tests/test_sghmc_fused.py``
  holds it to this module.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from torch.optim import Optimizer

from .checks import check_choice, check_int, check_positive

NOISE_FLOOR = 1e-16  # the floor of σ² (docs/method.md §3), keeps sqrt well defined
NOISES = ("torch", "counter")
_GOLDEN = 0x9E3779B9  # spreads the keys of one step's tensors apart


# ---- the counter-based Gaussian ----------------------------------------------------------------
def _mix32(x: torch.Tensor) -> torch.Tensor:
    """A 32-bit integer hash (Wellons' "lowbias32") on int32 tensors, wrapping on overflow;
    logical right shifts as arithmetic shifts masked to the kept bits."""
    x = x ^ ((x >> 16) & 0xFFFF)
    x = x * 0x7FEB352D
    x = x ^ ((x >> 15) & 0x1FFFF)
    x = x * -0x7B935975  # 0x846CA68B as a signed int32
    return x ^ ((x >> 16) & 0xFFFF)


def counter_pairs(n: int, key: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The two halves of :func:`counter_normal`: [⌈n/2⌉] cosines and [⌊n/2⌋] sines.

    Pair q < ⌈n/2⌉ hashes the counters 2q and 2q+1 (two keyed rounds each) into two 24-bit
    uniforms u1 ∈ (0, 1], u2 ∈ [0, 1); Box-Muller turns them into two independent standard
    normals r·cos(2πu2) and r·sin(2πu2), r = sqrt(−2 log u1)."""
    half = (n + 1) // 2
    r, angle = pair_polar(torch.arange(half, dtype=torch.int32, device=key.device), key)
    return r * torch.cos(angle), (r * torch.sin(angle))[: n - half]


def pair_polar(q: torch.Tensor, key: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Box-Muller's radius sqrt(−2 log u1) and angle 2πu2 of the pairs ``q`` (int32)."""
    k2 = _mix32(key + 0x2545F491)
    a = _mix32(_mix32(2 * q ^ key) + k2)
    b = _mix32(_mix32((2 * q + 1) ^ key) + k2)
    u1 = ((a >> 8) & 0xFFFFFF).to(torch.float32) * (1.0 / 16777216.0) + (1.0 / 16777216.0)
    u2 = ((b >> 8) & 0xFFFFFF).to(torch.float32) * (1.0 / 16777216.0)
    return torch.sqrt(-2.0 * torch.log(u1)), (2.0 * math.pi) * u2


def counter_normal(n: int, key: torch.Tensor) -> torch.Tensor:
    """[n] standard normal numbers, a pure function of ``key`` (a 0-d int32 tensor) and n:
    pair q of :func:`counter_pairs` gives elements q and q + ⌈n/2⌉."""
    return torch.cat(counter_pairs(n, key))


def tensor_keys(step_key: int, count: int) -> list[int]:
    """The keys of one step's ``count`` tensors, from the step's key (signed 32-bit ints)."""
    return [((step_key + _GOLDEN * j) & 0xFFFFFFFF) - ((step_key + _GOLDEN * j) & 0x80000000) * 2
            for j in range(count)]


def check_mdecay(mdecay: float, where: str = "") -> None:
    """The momentum decay m must lie in (0, 1): m = 1 stops the chain's momentum at once, m = 0
    never damps it."""
    check_positive("mdecay", mdecay, where=where)
    if mdecay >= 1:
        raise ValueError(f"{where}mdecay must be in (0, 1), got {mdecay!r}")

class SGHMC(Optimizer):
    """Scale-adapted SGHMC sampler; ``step()`` moves the chain one step.

    The hyper-parameters have no defaults here: their paper values and meanings are declared
    once, on :class:`rombrl_lite.bnn.BNNConfig` (``sghmc_lr``, ``mdecay``, ``grad_clip``,
    ``sghmc_noise``).

    Args:
        params: the parameters (or parameter groups) to sample.
        num_data: N, the data-set size; the potential is U = N·c.
        lr: ε, the step size (paper 2e-3; Hopper 1e-3).
        mdecay: m, momentum decay (paper 0.05), in (0, 1).
        scale: the temperature-inverse: the chain targets exp(−scale·U) (MuJoCo 5, Ant 25,
            toy 3, differential drive 1).
        burn_in: number of first steps that adapt M⁻¹; afterwards M⁻¹ is frozen. The flag
            :attr:`adapting` tells which phase the sampler is in; :meth:`start_burn_in` re-opens
            adaptation (e.g. a fresh burn-in on a warm-started chain).
        grad_clip: clip gradient elements to ±grad_clip (original code: 10; default None).
        generator: torch.Generator for the injected noise (same seed -> same chain).
        noise: where ξ comes from, "torch" or "counter" (module docstring).
    """

    def __init__(
        self,
        params: Iterable[torch.Tensor] | Iterable[dict],
        num_data: int,
        *,
        lr: float,
        mdecay: float,
        scale: float = 1.0,
        burn_in: int = 0,
        grad_clip: float | None = None,
        generator: torch.Generator | None = None,
        noise: str = "torch",
    ) -> None:
        check_positive("lr", lr, where="SGHMC: ")
        check_mdecay(mdecay, where="SGHMC: ")
        if grad_clip is not None:
            check_positive("grad_clip", grad_clip, where="SGHMC: ")
        check_positive("scale", scale, where="SGHMC: ")
        check_int("num_data", num_data, where="SGHMC: ")
        check_int("burn_in", burn_in, low=0, where="SGHMC: ")
        check_choice("noise", noise, NOISES, where="SGHMC: ")
        defaults = dict(lr=lr, mdecay=mdecay, scale=scale, num_data=num_data, grad_clip=grad_clip)
        super().__init__(params, defaults)
        self.generator = generator
        self.noise = noise
        self._burn_in_left = burn_in

    @property
    def adapting(self) -> bool:
        """True during burn-in, while M⁻¹ is being adapted."""
        return self._burn_in_left > 0

    def start_burn_in(self, steps: int) -> None:
        """Adapt M⁻¹ again for the next ``steps`` steps (the running estimates are kept)."""
        check_int("burn-in steps", steps, low=0, where="SGHMC: ")
        self._burn_in_left = steps

    def state_dict(self) -> dict:
        """The Optimizer state plus the remaining burn-in steps (for checkpoints)."""
        return super().state_dict() | {"burn_in_left": self._burn_in_left}

    def load_state_dict(self, state_dict: dict) -> None:
        state_dict = dict(state_dict)
        self._burn_in_left = int(state_dict.pop("burn_in_left", 0))
        super().load_state_dict(state_dict)

    # ---- one step ----------------------------------------------------------------------------
    @torch.no_grad()
    def step(self, closure=None):  # noqa: D102 (the Optimizer interface)
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            params = [p for p in group["params"] if p.grad is not None]
            if params:
                self._init_state(params)
                self._step_group(group, params)
        if self.adapting:
            self._burn_in_left -= 1
        return loss

    def _init_state(self, params: list[torch.Tensor]) -> None:
        for p in params:
            st = self.state[p]
            if not st:
                for name in ("tau", "g_bar", "v_hat", "m_inv"):
                    st[name] = torch.ones_like(p)
                st["v"] = torch.zeros_like(p)
            if "sigma" not in st:
                st["sigma"] = torch.empty_like(p)  # set at this step (no "sigma_key" yet)

    def _constants(self, group: dict) -> tuple[float, float, float, float]:
        """(2 ε_s² m, −ε_s⁴, 1 − m, −ε²): σ² = max(c0·M⁻¹ + c1, floor), v's decay and drift."""
        eps_s2 = group["lr"] ** 2 / (group["scale"] * group["num_data"])  # ε_s²
        return (2.0 * eps_s2 * group["mdecay"], -eps_s2 * eps_s2, 1.0 - group["mdecay"],
                -group["lr"] ** 2)

    def _refresh_sigma(self, group: dict, st: list[dict]) -> bool:
        """Whether σ must be recomputed this step: while adapting, or when the step size,
        friction, scale or N changed since it was (σ is kept while M⁻¹ is frozen)."""
        key = (group["lr"], group["mdecay"], group["scale"], group["num_data"])
        refresh = self.adapting or any(s.get("sigma_key") != key for s in st)
        for s in st:
            s["sigma_key"] = key
        return refresh

    def _grads(self, group: dict, params: list[torch.Tensor]) -> list[torch.Tensor]:
        grads = [p.grad for p in params]
        if group["grad_clip"] is not None:
            c = group["grad_clip"]
            grads = torch._foreach_clamp_max(torch._foreach_clamp_min(grads, -c), c)
        return grads

    def _step_group(self, group: dict, params: list[torch.Tensor]) -> None:
        """One step of one group; the counter noise's keys are drawn here, one per tensor."""
        keys = tensor_keys(self.step_key(), len(params)) if self.noise == "counter" else None
        self._update(group, params, keys)

    def _update(self, group: dict, params: list[torch.Tensor], keys: list[int] | None) -> None:
        """The step's arithmetic (docs/method.md §3, the module docstring's equations)."""
        st = [self.state[p] for p in params]
        c0, c1, decay, drift = self._constants(group)
        refresh = self._refresh_sigma(group, st)
        g = self._grads(group, params)
        tau, g_bar, v_hat, m_inv, sigma, v = ([s[k] for s in st] for k in (
            "tau", "g_bar", "v_hat", "m_inv", "sigma", "v"))
        if self.adapting:
            r = torch._foreach_reciprocal(torch._foreach_add(tau, 1.0))  # r = 1/(τ+1)
            shrink = torch._foreach_div(torch._foreach_mul(g_bar, g_bar), v_hat)  # ḡ²/v̂
            torch._foreach_addcmul_(tau, tau, shrink, value=-1.0)  # τ <- τ − τ·ḡ²/v̂ + 1
            torch._foreach_add_(tau, 1.0)
            torch._foreach_lerp_(g_bar, g, r)  # ḡ <- (1−r)ḡ + r g
            torch._foreach_lerp_(v_hat, torch._foreach_mul(g, g), r)  # v̂ <- (1−r)v̂ + r g²
            for m, vh in zip(m_inv, v_hat, strict=True):
                torch.rsqrt(vh, out=m)  # M⁻¹ = 1/sqrt(v̂)
        if refresh:  # σ = sqrt(max(c0·M⁻¹ + c1, 1e-16)) = sqrt(max(2 ε_s² m M⁻¹ − ε_s⁴, floor))
            for s, m in zip(sigma, m_inv, strict=True):
                torch.mul(m, c0, out=s)
            torch._foreach_add_(sigma, c1)
            torch._foreach_clamp_min_(sigma, NOISE_FLOOR)
            torch._foreach_sqrt_(sigma)
        xi = self._noise(params, keys)
        # v <- v − ε² M⁻¹ g − m v + σ·ξ;  θ <- θ + v   (decay = 1 − m, drift = −ε²)
        torch._foreach_mul_(v, decay)
        torch._foreach_addcmul_(v, m_inv, g, value=drift)
        torch._foreach_addcmul_(v, sigma, xi)
        torch._foreach_add_(params, v)

    def _noise(self, params: list[torch.Tensor], keys: list[int] | None) -> list[torch.Tensor]:
        """ξ for every element of the group: "torch": ONE ``normal_`` into a flat buffer, split
        in parameter order; "counter": :func:`counter_normal` per tensor, from its key."""
        if keys is not None:  # computed where the parameter lives (a pure function of the key)
            return [counter_normal(p.numel(), torch.tensor(k, dtype=torch.int32,
                                                           device=p.device)).view_as(p)
                    for p, k in zip(params, keys, strict=True)]
        sizes = [p.numel() for p in params]
        flat = torch.empty(sum(sizes), dtype=params[0].dtype)  # the CPU generator's draw ...
        flat.normal_(generator=self.generator)
        flat = flat.to(params[0].device)  # ... copied to a GPU's parameters (a no-op on CPU)
        return [c.view_as(p) for c, p in zip(flat.split(sizes), params, strict=True)]

    def step_key(self) -> int:
        """One step's key of the counter noise: a 31-bit draw from the generator."""
        return int(torch.randint(0, 2**31 - 1, (1,), generator=self.generator))
