"""Window samplers of dpocc.data: deterministic per (seed, epoch), complete, rank-split."""

from unittest import mock

from dpocc import data
from dpocc.data import EpochSampler, ShardedSequentialSampler


def test_epoch_sampler_depends_only_on_seed_and_epoch():
    a, b = EpochSampler(10, 25, seed=3), EpochSampler(10, 25, seed=3)
    a.set_epoch(4)
    b.set_epoch(4)
    assert list(a) == list(b)
    b.set_epoch(5)
    assert list(a) != list(b)
    assert list(EpochSampler(10, 25, seed=4)) != list(EpochSampler(10, 25, seed=3))


def test_epoch_sampler_draws_balanced_windows():
    s = EpochSampler(7, 20, seed=0)
    idx = list(s)
    assert len(idx) == len(s) == 20
    counts = [idx.count(i) for i in range(7)]
    assert max(counts) <= 3 and min(counts) >= 2  # consecutive permutations
    assert sorted(list(EpochSampler(7, 7, seed=1))) == list(range(7))


def test_samplers_split_across_ranks():
    seen_train, seen_eval = [], []
    for rank in range(3):
        with mock.patch.object(data, "_rank_world", return_value=(rank, 3)):
            s = EpochSampler(10, 10, seed=0)
            seen_train.append(list(s))
            assert len(s) == 4
            seen_eval.extend(ShardedSequentialSampler(10))
    assert sorted(seen_eval) == list(range(10))
    flat = [i for part in seen_train for i in part]
    assert len(flat) == 12 and set(flat) == set(range(10))
