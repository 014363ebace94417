"""The ``device`` setting (rombrl_lite.precision): checked before any work, and the GPU path's
pieces held to the CPU's on this CPU-only machine.

No GPU has run this code. What can be checked without one is checked here: the setting's
spelling and the machine check come before anything is written; and the numeric pieces that
run on the device (the network's cost and gradient, both SGHMC noises, the sampled models'
predictions with the CPU generator's noise, the policies' sampling, every task's reward) are
run on the fake tensors of torch's FakeTensorMode on a device that is not the CPU: they compute
no numbers, but refuse, as CUDA does, any operation that mixes a tensor of that device with a
CPU one (a 0-d CPU tensor and CPU indices allowed, as CUDA allows them). The stand-in device
is ``meta``: a CPU-only torch cannot fake "cuda" tensors through view operations. The loops
around them (the fit,
the simulation, the search) branch on computed values, which fake tensors do not have; they
move their data with the same calls (``.to(device)``, ``Trajectories.cpu``), which are no-ops
on the CPU, where the whole suite holds them to the committed results."""

import pytest
import torch
from torch._subclasses.fake_tensor import FakeTensorMode

from rombrl_lite import experiment, precision
from rombrl_lite.bnn import BNNConfig, ProbabilisticMLP
from rombrl_lite.config import ExperimentConfig
from rombrl_lite.envs import get_task
from rombrl_lite.envs.tasks import TASKS
from rombrl_lite.models import MinMaxScaler, RowGroups, SampledModels
from rombrl_lite.policies import make_policy
from rombrl_lite.sghmc import SGHMC
from rombrl_lite.sghmc_fused import FusedSGHMC

DEVICE = torch.device("meta")  # the stand-in for a GPU (see above)


@pytest.mark.parametrize("bad", ["gpu", "CPU", "cuda:x", "cuda:", "cuda0", 0, None])
def test_a_misspelt_device_is_named_before_any_work(bad, tmp_path):
    cfg = ExperimentConfig("hopper", "bnn_mlp", "smoke", options={"device": bad})
    said = "device must be 'cpu', 'cuda' or 'cuda:N'" if isinstance(bad, str) else \
        "option 'device' must be a string"
    with pytest.raises(ValueError, match=said):
        experiment.run(cfg, out_dir=tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA GPU")
def test_a_gpu_this_machine_lacks_is_refused_before_anything_is_written(tmp_path):
    cfg = ExperimentConfig("hopper", "bnn_mlp", "smoke", options={"device": "cuda"})
    with pytest.raises(ValueError, match=r"device='cuda'.*torch.cuda.is_available\(\) is False"):
        experiment.run(cfg, out_dir=tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
    # the setting itself is valid (a GPU machine runs it); "cpu" is the default
    assert experiment.resolve(cfg).device == "cuda"
    assert experiment.resolve(ExperimentConfig("hopper", "bnn_mlp", "smoke")).device == "cpu"


def test_the_cpu_device_leaves_the_cpu_path_as_it_was():
    """device='cpu' moves nothing: the sampled models' copy, the scaler and the noise are
    the CPU run's own numbers."""
    gen = torch.Generator().manual_seed(3)
    models = _models(gen)
    x = torch.randn(9, 5, generator=gen)
    same = models.to(torch.float32, device="cpu")
    assert torch.equal(same.predict_all(x), models.predict_all(x))
    a = models.predict_all(x, sample_noise=True, generator=torch.Generator().manual_seed(1))
    b = same.predict_all(x, sample_noise=True, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a, b)
    assert precision.torch_device("cpu") == torch.device("cpu")


def _models(gen: torch.Generator) -> SampledModels:
    net = ProbabilisticMLP(4, 5, 3, (16,), "relu", gen)
    xs, ys = MinMaxScaler(5), MinMaxScaler(3)
    xs.update(torch.randn(50, 5, generator=gen))
    ys.update(torch.randn(50, 3, generator=gen))
    return net.to_sampled([net.snapshot()], xs, ys, residual=True, output_clip=100.0)


def fake():
    """Inside: every new tensor is fake; modules are moved to DEVICE before (``Module.to`` cannot
    move a fake module)."""
    return FakeTensorMode(allow_non_fake_inputs=True)


def test_the_network_cost_and_gradient_run_on_the_device():
    gen = torch.Generator().manual_seed(0)
    net = ProbabilisticMLP(2, 7, 4, (32, 32), "relu", gen).to(DEVICE)
    with fake():
        xs, ys = torch.randn(2, 10, 7, device=DEVICE), torch.randn(2, 10, 4, device=DEVICE)
        net.cost(xs, ys, 100, BNNConfig()).sum().backward()
        assert all(p.grad is not None and p.grad.device == DEVICE for p in net.parameters())
        assert all(s.device.type == "cpu" for s in net.snapshot())  # samples: on the CPU


@pytest.mark.parametrize("cls", [SGHMC, FusedSGHMC])
def test_an_sghmc_step_runs_on_the_device_with_the_cpu_generator(cls):
    gen = torch.Generator().manual_seed(0)  # the CPU generator a CPU run draws from
    net = ProbabilisticMLP(1, 7, 4, (64, 64), "relu", gen).to(DEVICE)
    opt = cls(net.parameters(), 100, lr=1e-2, mdecay=0.05, scale=1.0, burn_in=1,
              generator=gen, noise="torch")
    with fake():
        for _ in range(2):  # a burn-in step and a sampling step
            opt.zero_grad()
            net.cost(torch.randn(1, 10, 7, device=DEVICE), torch.randn(1, 10, 4, device=DEVICE),
                     100, BNNConfig()).sum().backward()
            opt.step()
        assert all(p.device == DEVICE for p in net.parameters())
        # the counter noise from a step's keys (drawn on the CPU: a value, which fake tensors
        # do not have, so given here), computed where each parameter lives
        params = list(net.parameters())
        sampler = SGHMC(params, 100, lr=1e-2, mdecay=0.05, noise="counter")
        noise = sampler._noise(params, list(range(len(params))))
        assert all(xi.device == DEVICE and xi.shape == p.shape
                   for xi, p in zip(noise, params, strict=True))


def test_the_sampled_models_predict_on_the_device():
    gen = torch.Generator().manual_seed(0)
    models = _models(gen).to(torch.float32, device=DEVICE)
    assert models.device == DEVICE and models.x_scaler.low.device == DEVICE
    ignored = MinMaxScaler(5, ignore=(0, 1)).to(DEVICE)
    assert ignored._keep.device == DEVICE and ignored.low.device == DEVICE
    with fake():
        x = torch.randn(6, 5, device=DEVICE)
        assert models.predict_all(x, sample_noise=True, generator=gen).device == DEVICE
        # the row placement is computed from values (not fake tensors'): given here
        groups = RowGroups(torch.tensor([0, 1, 2, 3, 4, 5], device=DEVICE), 2)
        index = torch.tensor([0, 0, 1, 1, 2, 2], device=DEVICE)
        out = models.predict(x, index, sample_noise=True, generator=gen, groups=groups)
        assert out.shape == (6, 3) and out.device == DEVICE


@pytest.mark.parametrize("kind", ["mlp", "lstm"])
def test_the_policies_sample_on_the_device_with_the_cpu_generator(kind):
    gen = torch.Generator().manual_seed(0)
    policy = make_policy(kind, 6, 2).to(DEVICE)
    with fake():
        obs, prev = torch.randn(5, 6, device=DEVICE), torch.zeros(5, 2, device=DEVICE)
        state = policy.initial_state(5)
        for _ in range(2):
            action, state = policy.act(obs, prev, state, generator=gen)
            assert action.device == DEVICE


@pytest.mark.parametrize("name", TASKS)
def test_every_task_scores_steps_on_the_device(name):
    task = get_task(name)
    with fake():
        s = torch.randn(4, task.obs_dim, device=DEVICE)
        s_next = torch.randn(4, task.obs_dim, device=DEVICE)
        a = torch.randn(4, task.act_dim, device=DEVICE)
        assert task.reward_fn(s, a, s_next).device == DEVICE
        assert task.done_fn(s_next).device == DEVICE
        if task.terminal_fn is not None:
            assert task.terminal_fn(s_next).device == DEVICE
