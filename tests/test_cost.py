"""The cost columns (dpocc.cost): FLOP counts checked by hand, formatting, footnotes."""

from __future__ import annotations

import torch
from torch import nn

from dpocc.cost import (
    ForwardTimer,
    cost_cells,
    cost_note,
    cost_record,
    count_flops,
    format_parameters,
    format_significant,
    machine_marks,
)


def test_flops_of_a_convolution_and_a_linear_layer_by_hand():
    # a 3 x 3 convolution, 4 -> 6 channels on 10 x 12: 2 * C_in * C_out * k^2 FLOPs per pixel
    conv = nn.Conv2d(4, 6, 3, padding=1)
    assert count_flops(conv, torch.zeros(1, 4, 10, 12)) == 2 * 4 * 6 * 9 * 10 * 12
    # a 1 x 1 convolution 2 -> 3 on 3 x 7, a ReLU (not counted), then a linear layer 7 -> 5 on
    # the 3 * 3 rows of 7 it makes
    net = nn.Sequential(nn.Conv2d(2, 3, 1), nn.ReLU(), nn.Flatten(0, 2), nn.Linear(7, 5))
    expected = 2 * 2 * 3 * 1 * 3 * 7 + 2 * 7 * 5 * (3 * 3)
    assert count_flops(net, torch.zeros(1, 2, 3, 7)) == expected


def test_parameters_print_exactly():
    # two counts that both printed as 0.05M before
    assert format_parameters(45_838) == "45,838" and format_parameters(54_716) == "54,716"
    assert format_parameters(212_156) == "212,156" and format_parameters(0) == "0"
    assert format_parameters(None) == ""


def test_significant_digits():
    assert [format_significant(x) for x in (0.012345, 1.2345, 12.345, 1234.5, 0)] == [
        "0.0123",
        "1.23",
        "12.3",
        "1,234",
        "0",
    ]
    assert format_significant(None) == "" and format_significant(float("nan")) == ""


def test_timer_counts_windows_and_the_record_its_rate():
    timer = ForwardTimer()
    fn = timer.wrap(lambda x: x * 2)
    for _ in range(3):
        fn(torch.zeros(4, 2))
    assert timer.windows == 12 and timer.seconds > 0
    rec = cost_record(10, 2_000, timer.seconds, timer.windows, "cpu", 4)
    assert rec["windows_per_second"] == 12 / timer.seconds
    assert rec["threads"] == torch.get_num_threads() and rec["device"] == "cpu"
    assert cost_record(0, 0, 0.0, 0, "cpu", None)["windows_per_second"] is None


def _cost(machine: str, rate: float, flops: int = 3_450_000_000) -> dict:
    return {
        "parameters": 1,
        "flops_per_window": flops,
        "windows_per_second": rate,
        "device": "cpu",
        "machine": machine,
        "threads": 2,
        "batch_size": 8,
        "torch": "2.0",
    }


def test_cells_and_footnote_name_each_machine():
    one = [_cost("CPU A", 57.31), None]
    marks = machine_marks(one)
    assert cost_cells(one[0], marks) == ["3.45", "57.3"] and cost_cells(None, marks) == ["", ""]
    note = cost_note(one, ["Double-prong", "PredNet"])
    assert "on CPU A (cpu, 2 threads, torch 2.0)." in note
    assert "No cost for PredNet" in note
    two = [_cost("CPU A", 57.31), _cost("GPU B", 1200.0, 0), _cost("CPU A", 9.0)]
    marks = machine_marks(two)
    assert [cost_cells(c, marks)[1] for c in two] == ["57.3 [a]", "1,200 [b]", "9.00 [a]"]
    note = cost_note(two, ["x", "y", "z"])
    assert "[a] CPU A (cpu, 2 threads, torch 2.0): x, z" in note
    assert "[b] GPU B" in note and "No cost" not in note
