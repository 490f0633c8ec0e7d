"""PredRNN++ and MIM: cell equations by hand, state reset, time indexing, memory zig-zag."""

from __future__ import annotations

import math

import pytest
import torch

from dpocc.models import MIM, PredRNNpp
from dpocc.models.mim import PeepholeModule
from dpocc.models.predrnnpp import CausalLSTMCell, GradientHighwayUnit


def _sig(x):
    return 1.0 / (1.0 + math.exp(-x))


@pytest.mark.parametrize("name", ["predrnnpp", "predrnnpp_paper", "mim", "mim_paper"])
def test_output_zero_is_vacuous_and_output_one_reads_frame_zero(name, small_model, inputs):
    model = small_model(name)
    masses, mask = inputs(t=4)
    with torch.no_grad():
        pred = model(masses, mask)
        assert torch.count_nonzero(pred.masses[:, 0]) == 0
        # output 1 is a function of frame 0 alone: a batch of one sequence gives the same
        single = model(masses[:1, :2], mask[:1, :2])
    torch.testing.assert_close(single.masses[0, 1], pred.masses[0, 1])


@pytest.mark.parametrize("name", ["predrnnpp", "predrnnpp_paper", "mim", "mim_paper"])
def test_states_restart_at_every_call(name, small_model, inputs):
    model = small_model(name)
    masses, mask = inputs(t=4)
    other, _ = inputs(t=4, seed=5)
    with torch.no_grad():
        first = model(masses, mask).masses
        model(other, mask)  # a different sequence in between must leave no trace
        again = model(masses, mask).masses
    assert torch.equal(first, again)


def test_causal_lstm_cell_by_hand():
    """1x1 kernels, zero weights, chosen biases: the printed equations on scalars."""
    cell = CausalLSTMCell(in_channels=1, hidden=1, kernel_size=1)
    with torch.no_grad():
        for p in cell.parameters():
            p.zero_()
        cell.temporal.bias.copy_(torch.tensor([0.2, 0.4, 0.6]))  # [i, f, g]
        cell.spatial.bias.copy_(torch.tensor([-0.3, 0.1, 0.5]))  # [i', f', g']
        cell.memory.bias.fill_(0.7)
        cell.output_gate.bias.fill_(0.9)
        cell.cell_output.bias.fill_(-0.4)
        cell.cell_output.weight[0, 0] = 2.0  # W5 reads C_t with weight 2
    x = torch.zeros(1, 1, 2, 2)
    h, c, m = (torch.full((1, 1, 2, 2), v) for v in (0.0, 0.5, 0.25))
    h1, c1, m1 = cell(x, h, c, m)
    c_ref = _sig(0.4) * 0.5 + _sig(0.2) * math.tanh(0.6)
    m_ref = _sig(0.1) * math.tanh(0.7) + _sig(-0.3) * math.tanh(0.5)
    h_ref = math.tanh(0.9) * math.tanh(2.0 * c_ref - 0.4)
    assert c1[0, 0, 0, 0].item() == pytest.approx(c_ref, abs=1e-6)
    assert m1[0, 0, 0, 0].item() == pytest.approx(m_ref, abs=1e-6)
    assert h1[0, 0, 0, 0].item() == pytest.approx(h_ref, abs=1e-6)


def test_gradient_highway_unit_by_hand():
    ghu = GradientHighwayUnit(in_channels=1, hidden=1, kernel_size=1)
    with torch.no_grad():
        ghu.conv.weight.zero_()
        ghu.conv.bias.copy_(torch.tensor([0.3, -0.2]))  # [P, S]
    z = torch.full((1, 1, 2, 2), 0.8)
    out = ghu(torch.zeros(1, 1, 2, 2), z)
    s, p = _sig(-0.2), math.tanh(0.3)
    assert out[0, 0, 1, 1].item() == pytest.approx(s * p + (1 - s) * 0.8, abs=1e-6)


def test_peephole_module_by_hand():
    """MIM-N / MIM-S with per-pixel peepholes: each pixel uses its own weights."""
    mod = PeepholeModule(in_channels=1, hidden=1, kernel_size=1, height=1, width=2)
    with torch.no_grad():
        mod.conv.weight.zero_()
        mod.conv.bias.copy_(torch.tensor([0.1, 0.2, 0.3, 0.4]))  # [i, f, o, g]
        mod.peep_i.copy_(torch.tensor([[[0.5, -1.0]]]))
        mod.peep_f.copy_(torch.tensor([[[0.0, 2.0]]]))
        mod.peep_o.copy_(torch.tensor([[[1.5, 0.0]]]))
    q = torch.tensor([0.6, -0.2]).reshape(1, 1, 1, 2)
    out, q_new = mod(torch.zeros(1, 1, 1, 2), torch.zeros(1, 1, 1, 2), q)
    for px, (wi, wf, wo) in enumerate(((0.5, 0.0, 1.5), (-1.0, 2.0, 0.0))):
        q0 = q[0, 0, 0, px].item()
        q1 = _sig(0.2 + wf * q0) * q0 + _sig(0.1 + wi * q0) * math.tanh(0.4)
        o = _sig(0.3 + wo * q1)
        assert q_new[0, 0, 0, px].item() == pytest.approx(q1, abs=1e-6)
        assert out[0, 0, 0, px].item() == pytest.approx(o * math.tanh(q1), abs=1e-6)


@pytest.mark.parametrize("name", ["mim", "mim_paper"])
def test_mim_blocks_see_hidden_state_differences(name, small_model, inputs):
    """Layer 2's MIM-N reads H^1_t - H^1_{t-1} (printed: from the first step on, against the zero
    state at the first; released: its first call's output is dropped, see test_variants)."""
    model = small_model(name)
    block = model.blocks[0]
    calls = []
    original = block.non_stationary.forward

    def spy(u, v, q):
        calls.append(u.detach().clone())
        return original(u, v, q)

    block.non_stationary.forward = spy
    hidden = []
    first_forward = model.first.forward

    def record(*args):
        out = first_forward(*args)
        hidden.append(out[0].detach().clone())
        return out

    model.first.forward = record
    masses, mask = inputs(t=4)
    with torch.no_grad():
        model(masses, mask)
    assert len(calls) == 3
    torch.testing.assert_close(calls[0], hidden[0])  # first step: against the zero state
    for t in (1, 2):
        torch.testing.assert_close(calls[t], hidden[t] - hidden[t - 1])


@pytest.mark.parametrize("name", ["predrnnpp", "predrnnpp_paper"])
def test_predrnnpp_memory_zigzags_from_top_to_bottom(name, small_model, inputs):
    """Layer 1 at step t reads the memory the top layer wrote at step t - 1."""
    model = small_model(name)
    seen, written = [], []
    cells = model.cells

    def wrap(k, fn):
        def inner(x, h, c, m):
            out = fn(x, h, c, m)
            if k == 0:
                seen.append(m.detach().clone())
            if k == len(cells) - 1:
                written.append(out[2].detach().clone())
            return out

        return inner

    for k, cell in enumerate(cells):
        cell.forward = wrap(k, cell.forward)
    masses, mask = inputs(t=4)
    with torch.no_grad():
        model(masses, mask)
    assert torch.count_nonzero(seen[0]) == 0
    for t in (1, 2):
        torch.testing.assert_close(seen[t], written[t - 1])


def test_mim_grid_must_match_the_peephole_size(inputs):
    model = MIM(height=16, width=16, hidden_channels=2)
    masses, _ = inputs(t=2, h=8, w=8)
    with pytest.raises(ValueError, match="height x width = 16 x 16"):
        model(masses)


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"),
    [
        (PredRNNpp, {"kernel_size": 4}, "kernel_size"),
        (PredRNNpp, {"n_layers": 0}, "n_layers"),
        (MIM, {"height": 0}, "height"),
        (MIM, {"hidden_channels": 1.5}, "hidden_channels"),
    ],
)
def test_bad_config_names_the_field(cls, kwargs, field):
    with pytest.raises(ValueError, match=field):
        cls(**kwargs)
