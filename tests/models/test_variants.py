"""PredRNN++ and MIM as released vs as printed: sizes, distinguishing properties, references.

The reference forwards below are written gate by gate from the equations in the module
docstrings (one ``F.conv2d`` per gate and input tensor), not from the modules' code; they read the
modules' parameters through the gate order documented next to each convolution.
"""

from __future__ import annotations

from pathlib import Path

import hydra.utils
import pytest
import torch
import torch.nn.functional as F
from omegaconf import OmegaConf

from dpocc.models import MIM, PredRNNpp, valid_masses
from dpocc.models.mim import ReleasedMIMBlock
from dpocc.models.predrnnpp import CausalLSTMCell, ReleasedCausalLSTMCell

CONF = Path(__file__).resolve().parents[2] / "dpocc" / "conf" / "model"

sig, tanh = torch.sigmoid, torch.tanh


def _count(model):
    return sum(p.numel() for p in model.parameters())


# ---------------------------------------------------------------------------------------------
# Sizes


@pytest.mark.parametrize(
    ("make", "released", "paper"),
    [
        (lambda v: PredRNNpp(variant=v), 1_632_546, 1_778_594),  # 3 x 32, 5 x 5
        (lambda v: PredRNNpp(hidden_channels=12, kernel_size=3, variant=v), 84_926, 91_310),
        (lambda v: MIM(variant=v), 6_873_570, 6_938_914),  # 3 x 32, 3 x 3, 128 x 128
        (lambda v: MIM(height=48, width=48, hidden_channels=12, variant=v), 414_710, 424_094),
    ],
)
def test_exact_parameter_counts_of_both_variants(make, released, paper):
    assert _count(make("released")) == released
    assert _count(make("paper")) == paper


def test_released_counts_follow_from_the_equations():
    """Counted from the released equations: one biased convolution per input tensor and gate set."""
    conv = lambda c_in, c_out, k: c_in * c_out * k * k + c_out  # noqa: E731
    nh, k = 32, 5
    causal = lambda c_in: (  # noqa: E731
        conv(c_in, 7 * nh, k)  # X: i f g i' f' g' o
        + conv(nh, 4 * nh, k)  # H_{t-1}: i f g o
        + conv(nh, 3 * nh, k)  # C_{t-1}: i f g
        + conv(nh, 3 * nh, k)  # M: i' f' W_mm
        + conv(nh, 4 * nh, k)  # C_t: i' f' g' o
        + conv(nh, nh, k)  # M_t: o
        + conv(2 * nh, nh, 1)  # W_1x1
    )
    ghu = 2 * conv(nh, 2 * nh, k)
    assert _count(PredRNNpp()) == causal(2) + 2 * causal(nh) + ghu + conv(nh, 2, 1)

    k, hw = 3, 128 * 128
    st_lstm = 3 * conv(nh, 4 * nh, k) - conv(nh, 4 * nh, k) + conv(2, 4 * nh, k)
    st_lstm += conv(2 * nh, nh, 1)
    module = 2 * conv(nh, 4 * nh, k) + 3 * nh * hw
    block = conv(nh, 4 * nh, k) + conv(nh, 3 * nh, k) + conv(nh, 4 * nh, k)
    block += 2 * module + conv(2 * nh, nh, 1)
    assert _count(MIM()) == st_lstm + 2 * block + conv(nh, 2, 1)


@pytest.mark.parametrize("cls", [PredRNNpp, MIM])
def test_configs_default_to_released_and_switch_to_paper(cls):
    name = "predrnnpp" if cls is PredRNNpp else "mim"
    cfg = OmegaConf.load(CONF / f"{name}.yaml")
    assert cfg.variant == "released"
    assert cls().variant == "released"
    released = hydra.utils.instantiate(cfg)
    cfg.variant = "paper"
    paper = hydra.utils.instantiate(cfg)
    assert (released.variant, paper.variant) == ("released", "paper")
    assert _count(released) != _count(paper)


@pytest.mark.parametrize("cls", [PredRNNpp, MIM])
@pytest.mark.parametrize("bad", ["Released", "printed", None, 1])
def test_bad_variant_names_the_field_and_value(cls, bad):
    with pytest.raises(ValueError, match=rf"{cls.__name__}: variant must be .*got {bad!r}"):
        cls(hidden_channels=2, variant=bad)


# ---------------------------------------------------------------------------------------------
# Distinguishing properties, on one cell


def _random_(module, seed=0, scale=0.5):
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(scale * torch.randn(p.shape, generator=gen, dtype=p.dtype))
    return module


def _states(n, shape, seed=1):
    gen = torch.Generator().manual_seed(seed)
    return [torch.randn(shape, generator=gen, dtype=torch.float64) for _ in range(n)]


def test_released_causal_lstm_output_gate_reads_the_previous_hidden_state():
    """With H_{t-1}'s weights on i, f, g zeroed, H_{t-1} reaches H_t only through the output gate:
    C_t and M_t stay put, H_t moves. The printed cell has no such path (its W1 is the only reader
    of H_{t-1}), so zeroing W1's H part leaves H_t unchanged."""
    nh, shape = 3, (1, 3, 5, 5)
    released = _random_(ReleasedCausalLSTMCell(2, nh, 3).double())
    paper = _random_(CausalLSTMCell(2, nh, 3).double())
    with torch.no_grad():
        released.hidden_conv.weight[: 3 * nh].zero_()  # [i, f, g] from H_{t-1}
        paper.temporal.weight[:, 2 : 2 + nh].zero_()  # W1's H_{t-1} input channels
    x = _states(1, (1, 2, 5, 5), seed=2)[0]
    h, c, m = _states(3, shape)
    h2 = h + 1.0
    r1, r2 = released(x, h, c, m), released(x, h2, c, m)
    torch.testing.assert_close(r1[1], r2[1], rtol=0, atol=0)  # C_t
    torch.testing.assert_close(r1[2], r2[2], rtol=0, atol=0)  # M_t
    assert (r1[0] - r2[0]).abs().max() > 1e-3  # H_t moves through o
    p1, p2 = paper(x, h, c, m), paper(x, h2, c, m)
    torch.testing.assert_close(p1[0], p2[0], rtol=0, atol=0)


def test_released_causal_lstm_g_prime_ignores_the_incoming_memory():
    """Released: M enters M_t only through i', f' and tanh(W_mm * M); with those weights zeroed,
    M_t does not depend on M. Printed: g' = tanh(W2 * [X, C_t, M]) still reads M."""
    nh = 3
    released = _random_(ReleasedCausalLSTMCell(2, nh, 3).double())
    paper = _random_(CausalLSTMCell(2, nh, 3).double())
    with torch.no_grad():
        released.memory_conv.weight.zero_()
        paper.spatial.weight[: 2 * nh, 2 + nh :].zero_()  # i', f' from M
        paper.memory.weight.zero_()  # W3
    x = _states(1, (1, 2, 5, 5), seed=2)[0]
    h, c, m = _states(3, (1, nh, 5, 5))
    m2 = m + 1.0
    torch.testing.assert_close(released(x, h, c, m)[2], released(x, h, c, m2)[2], rtol=0, atol=0)
    assert (paper(x, h, c, m)[2] - paper(x, h, c, m2)[2]).abs().max() > 1e-3
    assert released.cell_output.kernel_size == (1, 1) and paper.cell_output.kernel_size == (3, 3)


def test_released_mim_block_output_gate_reads_the_incoming_memory():
    """Hand-checkable on 1 x 1 kernels with hidden = 1: all weights 0 except the memory
    convolution's o-weight w, so o = sigma(w M) and H^l_t = o tanh(b) with the 1 x 1 bias b."""
    block = ReleasedMIMBlock(1, 1, 1, 1, 1)
    with torch.no_grad():
        for p in block.parameters():
            p.zero_()
        block.memory_conv.weight[3] = 0.8  # [i', g', f', o]: o
        block.cell_output.bias.fill_(0.6)
    zero = torch.zeros(1, 1, 1, 1)
    m = torch.full((1, 1, 1, 1), 1.5)
    h = block(zero, zero, zero, zero, m, zero, zero, zero, torch.ones(1, 1, 1, 1))[0]
    expected = sig(torch.tensor(0.8 * 1.5)) * tanh(torch.tensor(0.6))
    assert h.item() == pytest.approx(expected.item(), abs=1e-7)


def test_released_mim_shares_the_input_weights_of_i_and_i_prime():
    """One x-weight feeds i (temporal) and i' (spatial): with every other weight 0 and only the
    x-weight of i set, both C_t (via i g) and M_t (via i' g') follow it."""
    block = ReleasedMIMBlock(1, 1, 1, 1, 1)
    with torch.no_grad():
        for p in block.parameters():
            p.zero_()
        block.input_conv.weight[0] = 2.0  # [i, g, f', o]: i
        block.hidden_conv.bias[1] = 0.5  # g = tanh(0.5)
        block.memory_conv.bias[1] = -0.4  # g' = tanh(-0.4)
    zero, one = torch.zeros(1, 1, 1, 1), torch.ones(1, 1, 1, 1)
    x = torch.full((1, 1, 1, 1), 0.7)
    _, c, m, *_ = block(x, zero, zero, zero, zero, zero, zero, zero, one)
    i = sig(torch.tensor(1.4))
    # MIM-S with zero weights: T = sigma(0) tanh(S_t) with S_t = sigma(0) * 0 + sigma(0) tanh(0) = 0
    assert c.item() == pytest.approx((i * tanh(torch.tensor(0.5))).item(), abs=1e-7)
    assert m.item() == pytest.approx((i * tanh(torch.tensor(-0.4))).item(), abs=1e-7)


# ---------------------------------------------------------------------------------------------
# Distinguishing properties, in the stack (hooks on the MIM-N modules)


def _record_mimn(model):
    """Record ``(u, v, q, output)`` of every MIM-N call, per block."""
    calls = [[] for _ in model.blocks]
    for j, block in enumerate(model.blocks):
        module = block.non_stationary
        original = module.forward

        def spy(u, v, q, _orig=original, _log=calls[j]):
            out = _orig(u, v, q)
            _log.append(tuple(t.detach().clone() for t in (u, v, q, out[0])))
            return out

        module.forward = spy
    return calls


def _record_first_layer(model):
    hidden = []
    original = model.first.forward

    def spy(*args):
        out = original(*args)
        hidden.append(out[0].detach().clone())
        return out

    model.first.forward = spy
    return hidden


def test_released_mim_cascades_mim_n_and_skips_it_at_the_first_step(small_model, inputs):
    model = small_model("mim")
    assert model.variant == "released"
    calls, hidden = _record_mimn(model), _record_first_layer(model)
    stationary_inputs = []
    original = model.blocks[0].stationary.forward

    def spy(u, v, q):
        stationary_inputs.append(u.detach().clone())
        return original(u, v, q)

    model.blocks[0].stationary.forward = spy
    masses, mask = inputs(t=5)
    with torch.no_grad():
        model(masses, mask)
    first, second = calls
    assert len(first) == len(second) == 4
    # Step 0: MIM-N's output is dropped (D_0 = 0), so MIM-S reads zeros.
    assert torch.count_nonzero(stationary_inputs[0]) == 0
    for t in range(1, 4):
        # Layer 2's MIM-N reads H^1_t - H^1_{t-1}; it convolves its own previous output.
        torch.testing.assert_close(first[t][0], hidden[t] - hidden[t - 1])
        prev = first[t - 1][3] if t > 1 else torch.zeros_like(first[t][3])
        torch.testing.assert_close(first[t][1], prev)
        torch.testing.assert_close(stationary_inputs[t], first[t][3])
        # Layer 3's MIM-N reads layer 2's MIM-N output of the same step (the cascade).
        torch.testing.assert_close(second[t][0], first[t][3])
    assert torch.count_nonzero(first[2][3]) > 0  # the property is not vacuous


def test_paper_mim_feeds_each_mim_n_its_own_lower_layer_difference(small_model, inputs):
    model = small_model("mim_paper")
    calls = _record_mimn(model)
    block_inputs = []
    original = model.blocks[1].forward

    def spy(x, *rest):
        block_inputs.append(x.detach().clone())
        return original(x, *rest)

    model.blocks[1].forward = spy
    masses, mask = inputs(t=5)
    with torch.no_grad():
        model(masses, mask)
    second = calls[1]
    torch.testing.assert_close(second[0][0], block_inputs[0])  # first step: against zero
    for t in range(1, 4):
        torch.testing.assert_close(second[t][0], block_inputs[t] - block_inputs[t - 1])
        assert not torch.allclose(second[t][0], calls[0][t][3])  # not the cascade
        torch.testing.assert_close(second[t][1], second[t][2])  # it convolves its state N


def test_released_mim_perturbing_layer_2_mim_n_moves_layer_3_mim_n(small_model, inputs):
    """A perturbation of layer 2's MIM-N output (through a forward hook) reaches layer 3's
    MIM-N input in the released variant, bit for bit the same perturbation."""
    model = small_model("mim")
    calls = _record_mimn(model)
    masses, mask = inputs(t=3)
    with torch.no_grad():
        model(masses, mask)
    base = [c[0].clone() for c in calls[1]]
    for log in calls:
        log.clear()
    delta = 0.25
    handle = model.blocks[0].non_stationary.register_forward_hook(
        lambda mod, args, out: (out[0] + delta, out[1])
    )
    with torch.no_grad():
        model(masses, mask)
    handle.remove()
    # step 0: MIM-N's output is multiplied by the first-step flag 0 before layer 3 sees it
    torch.testing.assert_close(calls[1][0][0], base[0])
    torch.testing.assert_close(calls[1][1][0], base[1] + delta)


# ---------------------------------------------------------------------------------------------
# Whole forwards against references written from the equations


def _gate(x, conv, j, k):
    """Gate block ``j`` (``k`` channels) of ``conv`` applied to ``x``: ``W_j * x + b_j``."""
    w, b = conv.weight[j * k : (j + 1) * k], conv.bias[j * k : (j + 1) * k]
    return F.conv2d(x, w, b, padding=w.shape[-1] // 2)


def _reference_predrnnpp(model, masses):
    k = model.hidden
    b, t_len, _, h, w = masses.shape
    zero = masses.new_zeros(b, k, h, w)
    hs, cs, m, z = [zero] * model.n_layers, [zero] * model.n_layers, zero, zero
    outs = [torch.zeros_like(masses[:, 0])]
    for t in range(1, t_len):
        x = masses[:, t - 1]
        for layer, cell in enumerate(model.cells):
            hp, cp = hs[layer], cs[layer]

            def g(inp, conv, j, _k=k):
                return _gate(inp, conv, j, _k)

            i = sig(
                g(x, cell.input_conv, 0) + g(hp, cell.hidden_conv, 0) + g(cp, cell.cell_conv, 0)
            )
            f = sig(
                g(x, cell.input_conv, 1) + g(hp, cell.hidden_conv, 1) + g(cp, cell.cell_conv, 1)
            )
            gg = tanh(
                g(x, cell.input_conv, 2) + g(hp, cell.hidden_conv, 2) + g(cp, cell.cell_conv, 2)
            )
            c = f * cp + i * gg
            i2 = sig(
                g(x, cell.input_conv, 3) + g(m, cell.memory_conv, 0) + g(c, cell.new_cell_conv, 0)
            )
            f2 = sig(
                g(x, cell.input_conv, 4) + g(m, cell.memory_conv, 1) + g(c, cell.new_cell_conv, 1)
            )
            g2 = tanh(g(x, cell.input_conv, 5) + g(c, cell.new_cell_conv, 2))
            m = f2 * tanh(g(m, cell.memory_conv, 2)) + i2 * g2
            o = tanh(
                g(x, cell.input_conv, 6)
                + g(hp, cell.hidden_conv, 3)
                + g(c, cell.new_cell_conv, 3)
                + g(m, cell.new_memory_conv, 0)
            )
            hs[layer] = o * tanh(g(torch.cat([c, m], dim=1), cell.cell_output, 0))
            cs[layer] = c
            x = hs[layer]
            if layer == 0:
                ghu = model.ghu
                p = tanh(g(x, ghu.input_conv, 0) + g(z, ghu.state_conv, 0))
                s = sig(g(x, ghu.input_conv, 1) + g(z, ghu.state_conv, 1))
                z = s * p + (1 - s) * z
                x = z
        outs.append(valid_masses(model.readout(hs[-1])))
    return torch.stack(outs, dim=1)


def _peephole(mod, u, v, q, k):
    def g(inp, conv, j):
        return _gate(inp, conv, j, k)

    i = sig(g(u, mod.input_conv, 0) + g(v, mod.state_conv, 0) + mod.peep_i * q)
    f = sig(g(u, mod.input_conv, 2) + g(v, mod.state_conv, 2) + mod.peep_f * q)
    q = f * q + i * tanh(g(u, mod.input_conv, 1) + g(v, mod.state_conv, 1))
    o = sig(g(u, mod.input_conv, 3) + g(v, mod.state_conv, 3) + mod.peep_o * q)
    return o * tanh(q), q


def _reference_mim(model, masses):
    k, n_layers = model.hidden, model.n_layers
    b, t_len, _, h, w = masses.shape
    zero = masses.new_zeros(b, k, h, w)
    hs, cs, m = [zero] * n_layers, [zero] * n_layers, zero
    ds, ns, ss = [zero] * (n_layers - 1), [zero] * (n_layers - 1), [zero] * (n_layers - 1)
    outs = [torch.zeros_like(masses[:, 0])]

    def g(inp, conv, j):
        return _gate(inp, conv, j, k)

    for t in range(1, t_len):
        x = masses[:, t - 1]
        cell = model.first  # [i, g, f, o] for X, H_{t-1} and M
        xs = [g(x, cell.input_conv, j) for j in range(4)]
        hh = [g(hs[0], cell.hidden_conv, j) for j in range(4)]
        mm = [g(m, cell.memory_conv, j) for j in range(4)]
        c = sig(xs[2] + hh[2]) * cs[0] + sig(xs[0] + hh[0]) * tanh(xs[1] + hh[1])
        m_new = sig(xs[2] + mm[2]) * m + sig(xs[0] + mm[0]) * tanh(xs[1] + mm[1])
        o = sig(xs[3] + hh[3] + mm[3])
        new_h = [o * tanh(g(torch.cat([c, m_new], dim=1), cell.cell_output, 0))]
        cs[0], m = c, m_new
        for layer in range(1, n_layers):
            block, j = model.blocks[layer - 1], layer - 1
            x = new_h[layer - 1]
            if t > 1:  # the release runs no MIM-N at its first step
                u = x - hs[0] if layer == 1 else ds[j - 1]
                ds[j], ns[j] = _peephole(block.non_stationary, u, ds[j], ns[j], k)
            xs = [g(x, block.input_conv, q) for q in range(4)]  # [i, g, f', o]
            hh = [g(hs[layer], block.hidden_conv, q) for q in range(3)]  # [i, g, o]
            mm = [g(m, block.memory_conv, q) for q in range(4)]  # [i', g', f', o]
            o = sig(xs[3] + hh[2] + mm[3])
            m_new = sig(xs[2] + mm[2]) * m + sig(xs[0] + mm[0]) * tanh(xs[1] + mm[1])
            t_out, ss[j] = _peephole(block.stationary, ds[j], cs[layer], ss[j], k)
            c = t_out + sig(xs[0] + hh[0]) * tanh(xs[1] + hh[1])
            new_h.append(o * tanh(g(torch.cat([c, m_new], dim=1), block.cell_output, 0)))
            cs[layer], m = c, m_new
        hs = new_h
        outs.append(valid_masses(model.readout(hs[-1])))
    return torch.stack(outs, dim=1)


def _lively_double(model, seed):
    """Random weights of a scale that keeps gates off their plateaus, in float64."""
    model = _random_(model.double(), seed=seed, scale=0.4)
    with torch.no_grad():
        model.readout.bias.fill_(0.3)
    return model


@pytest.mark.parametrize("channels_last", [False, True])
def test_released_predrnnpp_matches_a_reference_from_the_equations(channels_last, inputs):
    torch.manual_seed(0)
    model = _lively_double(PredRNNpp(3, 4, 3, channels_last=channels_last, output="paper"), seed=3)
    masses, _ = inputs(t=5, dtype=torch.float64)
    with torch.no_grad():
        ours = model(masses).masses
        ref = _reference_predrnnpp(model, masses)
    assert ref[:, 1:].std() > 0.01  # not a saturated, trivially equal output
    torch.testing.assert_close(ours, ref)


@pytest.mark.parametrize("channels_last", [False, True])
def test_released_mim_matches_a_reference_from_the_equations(channels_last, inputs):
    torch.manual_seed(0)
    net = MIM(16, 16, 3, 4, 3, channels_last=channels_last, output="paper")
    model = _lively_double(net, seed=4)
    masses, _ = inputs(t=5, dtype=torch.float64)
    with torch.no_grad():
        ours = model(masses).masses
        ref = _reference_mim(model, masses)
    assert ref[:, 1:].std() > 0.01
    torch.testing.assert_close(ours, ref)
