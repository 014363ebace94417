"""The SGHMC step of :mod:`rombrl_lite.sghmc`, compiled: one loop per tensor, noise included.

With the counter noise (``noise="counter"``) every number of a step is a function of the
element's index, so the whole step, the Gaussian included, can be computed element by element
in one pass over the parameters: ``torch.compile`` fuses the hash, Box-Muller, the adaptation
(burn-in) and the update into one C++ loop, which reads each state tensor once and writes it
once (the readable version makes ~15 passes, and torch's serial generator alone costs as much as
Adam's whole update on a 1M-parameter network; ``python -m benchmarks --only sghmc``).

:class:`FusedSGHMC` is :class:`~rombrl_lite.sghmc.SGHMC` with that step (one compiled graph for
all of a group's tensors, compiled once per network shape and cached on disk by torch) for
groups of at least :data:`FUSE_MIN` elements; with ``noise="torch"``, or a smaller group, it is
the readable sampler. The numbers are the readable step's up to float rounding (the compiled loop
contracts products into fused multiply-adds): ``tests/test_sghmc_fused.py`` holds the two chains
together. Where no compiler works (``torch.compile`` needs a C++ compiler on the CPU), the
readable step runs instead, after one warning.
"""

from __future__ import annotations

import functools
import warnings

import torch

from .sghmc import NOISE_FLOOR, SGHMC, counter_pairs, pair_polar, tensor_keys

FUSE_MIN = 1 << 13
"""Groups of at least this many elements take the compiled step: a paper network's 1.1M, and the
paper's 2x100 goal-switching network (11.6k), whose readable counter noise costs more than its
whole compiled step (measured on one thread of an AVX2-only EPYC, beside two runs: 1000 steps of
its fit 13.0 s readable, 5.5 s compiled; the compile, once per shape and machine, ~200 s, then
~15 s a process from torch's disk cache, against ~75 s saved per fit of 10 000 steps). Smaller
groups (tests, toy models) stay readable."""


def _noise(n: int, key: torch.Tensor) -> torch.Tensor:
    """:func:`~rombrl_lite.sghmc.counter_normal` element by element: element i < ⌈n/2⌉ is the
    cosine of pair i, element i >= ⌈n/2⌉ the sine of pair i − ⌈n/2⌉. Each element hashes its
    pair again (twice the hashing of the pairwise form), but the whole step stays one loop."""
    half = (n + 1) // 2
    i = torch.arange(n, dtype=torch.int32, device=key.device)
    second = i >= half
    r, angle = pair_polar(torch.where(second, i - half, i), key)
    return torch.where(second, r * torch.sin(angle), r * torch.cos(angle))


def _sample_step(thetas, vs, gs, m_invs, sigmas, keys, decay, drift):
    """Sampling, per tensor: v <- decay·v + drift·M⁻¹g + σξ; θ <- θ + v (M⁻¹, σ frozen). ξ's
    two halves are :func:`~rombrl_lite.sghmc.counter_pairs` (one loop over the pairs writes
    both; faster here than :func:`_noise`, slower in the burn-in step)."""
    for j, (theta, v, g, m_inv, sigma) in enumerate(zip(thetas, vs, gs, m_invs, sigmas,
                                                         strict=True)):
        n = theta.numel()
        half = (n + 1) // 2
        cos, sin = counter_pairs(n, keys[j])
        for part, xi in ((slice(0, half), cos), (slice(half, n), sin)):
            new_v = (v.view(-1)[part] * decay + drift * (m_inv.view(-1)[part] * g.view(-1)[part])
                     + sigma.view(-1)[part] * xi)
            v.view(-1)[part].copy_(new_v)
            theta.view(-1)[part].add_(new_v)


def _adapt_step(thetas, vs, gs, taus, g_bars, v_hats, keys, c0, c1, decay, drift):
    """Burn-in, per tensor: the adaptation of τ, ḡ, v̂, then the update with M⁻¹ = 1/sqrt(v̂)
    and σ computed on the fly (they are stored once, when burn-in ends: 11 passes over the
    parameters instead of 15)."""
    for j, (theta, v, g, tau, g_bar, v_hat) in enumerate(zip(thetas, vs, gs, taus, g_bars,
                                                              v_hats, strict=True)):
        xi = _noise(theta.numel(), keys[j]).view_as(theta)
        r = 1.0 / (tau + 1.0)
        new_v_hat = torch.lerp(v_hat, g * g, r)
        m_inv = torch.rsqrt(new_v_hat)
        sigma = torch.sqrt(torch.clamp_min(m_inv * c0 + c1, NOISE_FLOOR))
        new_v = v * decay + drift * (m_inv * g) + sigma * xi
        tau.copy_(tau - tau * (g_bar * g_bar / v_hat) + 1.0)
        g_bar.copy_(torch.lerp(g_bar, g, r))
        v_hat.copy_(new_v_hat)
        v.copy_(new_v)
        theta.add_(new_v)


@functools.cache
def _compiled():
    """The two compiled steps, or None (with one warning) when torch.compile does not work."""
    try:
        sample = torch.compile(_sample_step, dynamic=False, fullgraph=True)
        adapt = torch.compile(_adapt_step, dynamic=False, fullgraph=True)
        x = torch.ones(7)
        sample([x.clone()], [x.clone()], [x], [x], [x], torch.ones(1, dtype=torch.int32),
               torch.tensor(0.5), torch.tensor(-0.1))
    except Exception as err:  # noqa: BLE001 (any compiler failure means: no fused step)
        warnings.warn(f"SGHMC: torch.compile does not work here ({type(err).__name__}: "
                      f"{str(err).splitlines()[0][:200] if str(err) else ''}); the readable "
                      f"step runs instead (same chain, slower)", stacklevel=2)
        return None
    return sample, adapt


class FusedSGHMC(SGHMC):
    """:class:`~rombrl_lite.sghmc.SGHMC` whose step is compiled when the noise is "counter"
    (module docstring). Same arguments; ``fused=False`` keeps the readable step."""

    def __init__(self, *args, fused: bool = True, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.fused = fused
        self._stale: set[int] = set()  # groups whose M⁻¹ and σ the burn-in kernel left unset

    def state_dict(self) -> dict:
        for index in list(self._stale):
            self._store_m_inv_and_sigma(index)
        return super().state_dict()

    def _store_m_inv_and_sigma(self, index: int) -> None:
        """M⁻¹ = 1/sqrt(v̂) and σ of a group after compiled burn-in steps."""
        group = self.param_groups[index]
        c0, c1, _, _ = self._constants(group)
        for p in group["params"]:
            s = self.state.get(p)
            if s:
                torch.rsqrt(s["v_hat"], out=s["m_inv"])
                torch.sqrt(torch.clamp_min(s["m_inv"] * c0 + c1, NOISE_FLOOR), out=s["sigma"])
        self._stale.discard(index)

    def _step_group(self, group: dict, params: list[torch.Tensor]) -> None:
        large = sum(p.numel() for p in params) >= FUSE_MIN
        on_cpu = params[0].device.type == "cpu"  # CPU loops; a GPU takes the readable step
        kernels = _compiled() if self.fused and self.noise == "counter" and large and on_cpu \
            else None
        if kernels is None or not all(p.is_contiguous() for p in params):
            return super()._step_group(group, params)
        key_ints = tensor_keys(self.step_key(), len(params))
        keys = torch.tensor(key_ints, dtype=torch.int32)
        st = [self.state[p] for p in params]
        c0, c1, decay, drift = (torch.tensor(c) for c in self._constants(group))
        refresh = self._refresh_sigma(group, st)
        lists = [params, *([s[k] for s in st] for k in ("v",)), self._grads(group, params),
                 *([s[k] for s in st] for k in ("m_inv", "sigma"))]
        sample, adapt = kernels
        index = next(i for i, g in enumerate(self.param_groups) if g is group)
        try:
            if self.adapting:
                adapt(*lists[:3], *([s[k] for s in st] for k in ("tau", "g_bar", "v_hat")), keys,
                      c0, c1, decay, drift)
                self._stale.add(index)
                return None
            if index in self._stale:  # the first step after burn-in
                self._store_m_inv_and_sigma(index)
            elif refresh:  # σ after a change of ε, m, scale or N
                for s in st:
                    torch.sqrt(torch.clamp_min(s["m_inv"] * c0 + c1, NOISE_FLOOR), out=s["sigma"])
            sample(*lists, keys, decay, drift)
        except Exception as err:  # noqa: BLE001 (a compile failure: the kernel has not run)
            warnings.warn(f"SGHMC: the compiled step failed ({type(err).__name__}); the "
                          f"readable step runs from here on (same numbers, slower)", stacklevel=3)
            self.fused = False
            if index in self._stale:
                self._store_m_inv_and_sigma(index)
            for s in st:
                s.pop("sigma_key", None)  # recompute σ in the readable step
            self._update(group, params, key_ints)
        return None
