"""The online posterior update (docs/method.md §5): the next posterior from the previous samples.

After iteration l the data are D_{l+1} = D_l ∪ D_new and θ_1..θ_k are the samples of iteration l.
Instead of refitting p(θ | D_{l+1}) from scratch, SGHMC samples the potential

    U(θ) = −log p(D_new | θ) + Σ_{x ∈ D_l} Σ_i w_i(x) (log p(x | θ_i) − log p(x | θ)) − log p(θ),

whose middle term approximates KL(p(D_l | θ_l) ‖ p(D_l | θ)), with the weights of the original
code: w_i(x) = softmax_i log p(x | θ_i), the previous samples' likelihoods normalised over i for
each old point (the prior term −log p(θ) is the Normal-Gamma prior of ``bnn.py``). Each
minibatch holds ``batch_size`` old rows and ``batch_size`` new rows (i.i.d. draws; the original
code: 100 + 100).

Since Σ_i w_i(x) = 1 and the w_i do not depend on θ, the KL term's gradient is
−Σ_x ∇ log p(x | θ): exactly the gradient of the plain negative log-likelihood of the old
minibatch. The update *is* balanced old/new replay; only its value differs (by a constant
in θ). :class:`OnlinePotential` computes the formula as written so that this can be seen
(``tests/test_online.py`` checks the gradients against replay).

The same potential serves both models of the paper's online variants: the BNN samples it (Adam
pre-training, a fresh burn-in, thinned samples: :meth:`BNN.fit_cost
<rombrl_lite.bnn.BNN.fit_cost>`), and online ME-TRPO trains each ensemble member on it with Adam,
warm-started, its KL weights from the previous members (:meth:`Ensemble.fit_cost
<rombrl_lite.ensemble.Ensemble.fit_cost>`). Every member draws its own minibatch rows.

Units: both log-likelihoods are densities of the original targets (Δ = s' − s for dynamics):
the network's scaled density plus the log-Jacobian of the target scaler, so that the KL term is
0 when θ equals the only previous sample.
"""

from __future__ import annotations

import math

import torch

from .bnn import ProbabilisticMLP, StackedRegressor, as_2d
from .models import SampledModels


class OnlinePotential:
    """c(θ) = U(θ) / N on an old + new minibatch (the per-datapoint cost SGHMC and Adam take).

    Args:
        model: the BNN chain or the ensemble (its network, scalers, config and generator).
        xs_old, ys_old: scaled inputs and targets of D_l (``model.widen_and_scale`` rows).
        xs_new, ys_new: scaled inputs and targets of the new data.
        old_loglik: [k, N_old], log p(x | θ_i) of every old point under each previous sample, in
            original target units (``SampledModels.log_likelihood``).
    """

    def __init__(self, model: StackedRegressor, xs_old: torch.Tensor, ys_old: torch.Tensor,
                 xs_new: torch.Tensor, ys_new: torch.Tensor, old_loglik: torch.Tensor) -> None:
        if old_loglik.dim() != 2 or old_loglik.shape[1] != xs_old.shape[0]:
            raise ValueError(f"old_loglik must be [k, {xs_old.shape[0]}] (one column per old "
                             f"point), got {tuple(old_loglik.shape)}")
        if xs_old.shape[0] == 0 or xs_new.shape[0] == 0:
            raise ValueError(f"the online update needs old and new data, got "
                             f"{xs_old.shape[0]} old and {xs_new.shape[0]} new rows")
        if not bool(torch.isfinite(old_loglik).all()):
            raise ValueError("old_loglik contains NaN or inf (a previous sample diverges on the "
                             "old data)")
        self.model = model
        self.xs_old, self.ys_old, self.xs_new, self.ys_new = xs_old, ys_old, xs_new, ys_new
        self.weights = torch.softmax(old_loglik, dim=0)  # w_i(x): Σ_i w_i(x) = 1 per old point
        self.reference = (self.weights * old_loglik).sum(0)  # Σ_i w_i(x) log p(x | θ_i)
        # log p(y) = log p_scaled(y_s) + Σ_d log(dy_s/dy): scaled density -> original units
        self.log_jacobian = float(model.y_scaler.factor().log().sum())

    @property
    def num_data(self) -> int:
        """N = |D_l| + |D_new|."""
        return self.xs_old.shape[0] + self.xs_new.shape[0]

    def loglik(self, net: ProbabilisticMLP, xs: torch.Tensor, ys: torch.Tensor) -> torch.Tensor:
        """[members, B]: log p(y | x, θ) in original target units (Gaussian, all constants)."""
        d = ys.shape[-1]
        return -net.row_nll(xs, ys) - 0.5 * d * math.log(2 * math.pi) + self.log_jacobian

    def terms(self, old_rows: torch.Tensor, new_rows: torch.Tensor) -> dict[str, torch.Tensor]:
        """The three terms of U on given minibatch rows ([B] shared by all members, or
        [members, B]), each a [members] per-datapoint mean: ``new`` = −log p(x | θ) over the
        new rows, ``kl`` = Σ_i w_i (log p(x | θ_i) − log p(x | θ)) over the old rows,
        ``prior`` = −log p(θ)."""
        net = self.model.net
        new = -self.loglik(net, self.xs_new[new_rows], self.ys_new[new_rows]).mean(-1)
        old = self.loglik(net, self.xs_old[old_rows], self.ys_old[old_rows])
        kl = (self.reference[old_rows] - old).mean(-1)
        return {"new": new, "kl": kl, "prior": net.neg_log_prior(self.model.config)}

    def cost(self) -> torch.Tensor:
        """Σ over members of U/N on a fresh minibatch: ``batch_size`` old and ``batch_size`` new
        rows per member, i.i.d."""
        b, g, k = self.model.config.batch_size, self.model.generator, self.model.net.members
        old_rows = torch.randint(self.xs_old.shape[0], (k, b), generator=g)
        new_rows = torch.randint(self.xs_new.shape[0], (k, b), generator=g)
        device = self.xs_old.device  # drawn on the CPU (as a CPU run), used where the data are
        t = self.terms(old_rows.to(device), new_rows.to(device))
        n_old, n_new = self.xs_old.shape[0], self.xs_new.shape[0]
        return ((n_new * t["new"] + n_old * t["kl"] + t["prior"]) / self.num_data).sum()


COMPACT = "data_log_likelihood"
"""The key of a compacted checkpoint's ``models`` entry: :func:`data_log_likelihood` of the data."""


def data_log_likelihood(previous: SampledModels, x_old: torch.Tensor,
                        y_old: torch.Tensor) -> torch.Tensor:
    """[k, N_old]: log p(y | x, θ_i) of every old row under each previous sample, all that the
    next online fit needs of the samples (a compacted checkpoint keeps this instead of them:
    ``rombrl_lite.experiment.compact_checkpoint``)."""
    with torch.no_grad():
        return previous.log_likelihood(x_old, y_old)


def online_potential(model: StackedRegressor, x_old, y_old, x_new, y_new,
                     previous: SampledModels | torch.Tensor) -> OnlinePotential:
    """The potential of the next online fit (docs/method.md §5): the scalers widen over all the
    data (as in the offline fit), and the previous samples' likelihoods of the old data give
    the KL term's weights. ``x_old, y_old``: D_l; ``x_new, y_new``: the new data;
    ``previous``: the k samples (or members) fitted on D_l, or their
    :func:`data_log_likelihood` of D_l ([k, |D_l|])."""
    if not isinstance(previous, (SampledModels, torch.Tensor)):
        raise TypeError(f"previous must be the last fit's SampledModels (or their log-"
                        f"likelihoods of the old data), got {type(previous).__name__}")
    x_old, x_new = as_2d("x_old", x_old, model.in_dim), as_2d("x_new", x_new, model.in_dim)
    y_old, y_new = as_2d("y_old", y_old, model.out_dim), as_2d("y_new", y_new, model.out_dim)
    n_old = x_old.shape[0]
    xs, ys = model.widen_and_scale(torch.cat([x_old, x_new]), torch.cat([y_old, y_new]))
    old_loglik = (previous if isinstance(previous, torch.Tensor)
                  else data_log_likelihood(previous, x_old, y_old))
    return OnlinePotential(model, xs[:n_old], ys[:n_old], xs[n_old:], ys[n_old:],
                           old_loglik.to(xs.device))


def fit_online(model: StackedRegressor, x_old, y_old, x_new, y_new,
               previous: SampledModels | torch.Tensor) -> SampledModels:
    """The next posterior samples (BNN) or members (ensemble) from the previous ones: the
    model's schedule (SGHMC, or Adam) on :func:`online_potential`, warm-started."""
    potential = online_potential(model, x_old, y_old, x_new, y_new, previous)
    return model.fit_cost(potential.cost, potential.num_data)
