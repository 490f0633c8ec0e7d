"""Small models and inputs shared by the model tests (tiny grids, few frames, few channels)."""

from __future__ import annotations

import pytest
import torch

from dpocc.models import MIM, TAU, DoubleProng, PredNet, PredRNNpp, SimVP
from dpocc.models.recurrent import RecurrentForecaster

GRID = 16
FRAMES = 5


@pytest.fixture(autouse=True)
def _one_thread():
    """Run the tiny model tests on one thread.

    Their tensors are far too small to gain from a second OpenMP thread, and on a busy shared
    machine the spinning barriers of a 2-thread pool make them several times slower.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _small(name: str, **kw):
    if name.endswith("_paper"):  # "predrnnpp_paper", "mim_paper": the printed-equation variants
        name, kw = name.removesuffix("_paper"), {"variant": "paper", **kw}
    if name == "prednet":
        return PredNet(stack_sizes=(2, 4, 6), **kw)
    if name == "double_prong":
        return DoubleProng(
            static_stack_sizes=(2, 4, 6), dynamic_stack_sizes=(2, 4), dynamic_dilation=(1, 2), **kw
        )
    if name == "predrnnpp":
        return PredRNNpp(n_layers=3, hidden_channels=4, kernel_size=3, **kw)
    if name == "mim":
        return MIM(height=GRID, width=GRID, n_layers=3, hidden_channels=4, kernel_size=3, **kw)
    if name in ("simvp", "tau"):  # 2 frames per call: T = 5 spans a prefix and two blocks
        cls = SimVP if name == "simvp" else TAU
        return cls(frames=2, hid_S=4, hid_T=8, N_S=2, N_T=3, mlp_ratio=2.0, **kw)
    raise KeyError(name)


def _lively(model: torch.nn.Module) -> torch.nn.Module:
    """Give a randomly initialized model non-trivial outputs.

    With the paper's output head and default initialization the output convolution often sits
    below 0 everywhere, so ``valid_masses`` maps every cell to 0 and nothing could be seen to
    depend on anything; the residual head's output convolution starts at zero, so its output
    does not depend on the states. Random output weights and a positive output bias make the
    predictions depend on everything, random peephole weights make MIM's per-pixel paths
    take part, and layer scales of 0.5 SimVP's translator blocks.
    """
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        prongs = [model]
        if isinstance(model, DoubleProng):
            prongs = [model.static_prong, model.dynamic_prong]
        for m in prongs:
            head = m.ahat[0] if isinstance(m, PredNet) else m.readout
            if not head.weight.any():  # the residual head starts at zero: persistence
                head.weight.copy_(0.3 * torch.randn(head.weight.shape, generator=gen))
            if isinstance(m, PredNet):
                m.ahat[0].bias.fill_(0.3)
            elif isinstance(m, RecurrentForecaster | SimVP):
                m.readout.bias.fill_(0.3)
                m.readout.weight.mul_(4.0)
        for name, p in model.named_parameters():
            if "peep" in name:
                p.copy_(0.5 * torch.randn(p.shape, generator=gen))
            if "layer_scale" in name:  # SimVP's translator blocks start at 0.01 of their branch
                p.fill_(0.5)
    return model


@pytest.fixture
def small_model():
    """``small_model(name, **kwargs)``: a seeded, lively tiny model of the given kind."""

    def make(name: str, seed: int = 0, **kw):
        torch.manual_seed(seed)
        return _lively(_small(name, **kw))

    return make


@pytest.fixture
def lively():
    return _lively


def random_inputs(
    b: int = 2, t: int = FRAMES, h: int = GRID, w: int = GRID, seed: int = 0, dtype=torch.float32
):
    """Valid random masses ``(b, t, 2, h, w)`` and a binary mask ``(b, t, h, w)``."""
    gen = torch.Generator().manual_seed(seed)
    raw = torch.rand(b, t, 2, h, w, generator=gen, dtype=torch.float64)
    masses = raw / raw.sum(dim=2, keepdim=True).clamp_min(1.0)
    mask = torch.rand(b, t, h, w, generator=gen) < 0.3
    return masses.to(dtype), mask


@pytest.fixture
def inputs():
    """``inputs(b, t, h, w, seed, dtype)`` -> ``(masses, mask)``."""
    return random_inputs
