"""Kinematics of the simulated agents: bounds respected, nobody overlaps, things stop and go."""

import hashlib
from collections import Counter

import numpy as np
import pytest

from dpocc.sources.sim.agents import DT, TrajectoryTable
from dpocc.sources.sim.config import AgentsConfig, SceneConfig, coerce
from dpocc.sources.sim.geometry import PolylineTable, rect_corners, rects_overlap
from dpocc.sources.sim.scenery import build_scenery
from dpocc.sources.sim.traffic import simulate_traffic
from dpocc.sources.sim.world import build_city

FRAMES = 80


def run(seed: int, frames: int = FRAMES, **agents):
    scene = coerce(SceneConfig, None, "scene")
    cfg = coerce(AgentsConfig, agents or None, "agents")
    entropy = (seed, 12345)
    city = build_city(scene, entropy, 700.0)
    trs, ego, warm = simulate_traffic(city, cfg, entropy, frames)
    return city, cfg, trs, ego, warm


@pytest.fixture(scope="module", params=[0, 1])
def sim(request):
    return run(request.param)


def bounds(cfg, cls):
    c = {"vehicle": cfg.vehicle, "cyclist": cfg.cyclist, "pedestrian": cfg.pedestrian}
    if cls == "ego":
        e = cfg.ego
        return cfg.vehicle.max_speed, e.max_accel, e.max_decel, cfg.vehicle.max_yaw_rate
    k = c[cls]
    return k.max_speed, k.max_accel, k.max_decel, k.max_yaw_rate


def test_speed_acceleration_yaw_rate_within_bounds(sim):
    _, cfg, trs, ego, _ = sim
    moving = 0
    for tr in [*trs, ego]:
        if tr.agent.route is None:
            assert np.all(tr.v == 0)
            continue
        vmax, amax, bmax, wmax = bounds(cfg, tr.agent.cls)
        assert np.all(tr.v >= 0) and np.all(tr.v <= vmax + 1e-9)
        a = np.diff(tr.v) / DT
        assert np.all(a <= amax + 1e-6), (tr.agent.cls, a.max())
        assert np.all(a >= -bmax - 1e-6), (tr.agent.cls, a.min())
        # yaw rate from the headings of the recorded poses (10 Hz)
        _, _, _, h = tr.pose_at(tr.steps.astype(float))
        w = np.abs(np.diff(np.unwrap(h))) / DT
        assert np.all(w <= wmax * 1.05 + 1e-6), (tr.agent.cls, w.max())
        # positions advance by the speed integrated over the step
        _, x, y, _ = tr.pose_at(tr.steps.astype(float))
        chord = np.hypot(np.diff(x), np.diff(y))
        arc = 0.5 * (tr.v[:-1] + tr.v[1:]) * DT
        assert np.all(chord <= arc + 1e-6)
        moving += int(np.any(tr.v > 1.0))
    assert moving > 10


def _rects_at(trs, step):
    out = []
    for tr in trs:
        present, x, y, h = tr.pose_at(float(step))
        if bool(present):
            out.append((float(x), float(y), float(h), *tr.agent.size[:2]))
    return np.array(out)


def test_agents_never_overlap(sim):
    city, _cfg, trs, ego, warm = sim
    allt = [*trs, ego]
    # parked cars of the scenery are obstacles too
    _, ex, ey, _ = ego.pose_at(np.arange(warm, warm + FRAMES, 10).astype(float))
    scen = build_scenery(city, np.stack([ex, ey], 1), (0, 1), 80.0, {"downtown": 1.0}, (0.9, 0.9))
    parked = np.array(
        [
            (o.center[0], o.center[1], o.heading, o.size[0], o.size[1])
            for o in scen.objects
            if o.track_id.startswith("parked")
        ]
    ).reshape(-1, 5)
    for step in range(warm, warm + FRAMES):
        r = np.concatenate([_rects_at(allt, step).reshape(-1, 5), parked])
        d = np.hypot(r[:, None, 0] - r[None, :, 0], r[:, None, 1] - r[None, :, 1])
        reach = np.hypot(r[:, 3], r[:, 4]) / 2
        ii, jj = np.nonzero(np.triu(d < reach[:, None] + reach[None, :], 1))
        if len(ii) == 0:
            continue
        c = rect_corners(r[:, 0], r[:, 1], r[:, 2], r[:, 3], r[:, 4])
        hit = rects_overlap(c[ii], c[jj])
        assert not hit.any(), f"overlap at step {step}: {r[ii[hit]]} {r[jj[hit]]}"


def test_starting_stopping_and_waiting_happen(sim):
    _, _, trs, _ego, _warm = sim
    starts = stops = waits = 0
    for tr in trs:
        if tr.agent.cls != "vehicle":
            continue
        v = tr.v
        fast = v > 2.0
        still = v < 0.05
        if np.any(fast) and np.any(still):
            first_still = np.argmax(still)
            if np.any(fast[:first_still]):
                stops += 1
            if np.any(fast[first_still:]):
                starts += 1
        if still.sum() >= 20:
            waits += 1
    assert stops >= 1 and starts >= 1 and waits >= 1, (stops, starts, waits)


def test_some_vehicles_faster_than_the_ego():
    _, _, trs, ego, warm = run(3, frames=60)
    ego_mean = ego.v[warm:].mean()
    faster = [tr for tr in trs if tr.agent.cls == "vehicle" and tr.v.max() > ego.v.max()]
    assert faster, ego_mean


def test_pedestrians_cross_at_crosswalks():
    _city, _, trs, _, _ = run(4, frames=150)
    crossed = 0
    for tr in trs:
        ag = tr.agent
        if ag.cls != "pedestrian" or ag.route is None:
            continue
        for ev in ag.route.events:
            if ev.crossing and tr.s[-1] > ev.chain[1].s_exit:
                crossed += 1
    assert crossed >= 1


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5, 13))
def test_bounds_and_overlaps_more_seeds(seed):
    s = run(seed, frames=200)
    test_speed_acceleration_yaw_rate_within_bounds(s)
    test_agents_never_overlap(s)


PINNED_DIGEST = "6f0fff3d5f2c6d07972acc6f71f54a686fc85c177b1d255c28aa1cb7a1a3cf42"


def _digest(trs, ego) -> str:
    """sha256 over every trajectory (ego first): identity, steps, s, v, a and the pose half a
    step after each recorded step, floats rounded to 1e-6 so last-bit noise cannot flip it."""
    h = hashlib.sha256()
    for tr in [ego, *trs]:
        ag = tr.agent
        ident = (ag.uid, ag.cls, ag.body, ag.paint, ag.route is None, int(tr.steps[0]))
        h.update(repr((*ident, len(tr.steps))).encode())
        _, x, y, hd = tr.pose_at(tr.steps.astype(float) + 0.5)
        for arr in (np.asarray(ag.size), tr.s, tr.v, tr.a, x, y, hd):
            h.update((np.round(np.asarray(arr, np.float64), 6) + 0.0).tobytes())
    return h.hexdigest()


def test_output_pinned():
    """The traffic of one small seeded case, pinned to values recorded from the simulator
    before traffic.py was split into modules: any change of behaviour fails here."""
    scene = coerce(SceneConfig, None, "scene")
    cfg = coerce(AgentsConfig, None, "agents")
    entropy = (3, 777)
    city = build_city(scene, entropy, 500.0)
    trs, ego, warm = simulate_traffic(city, cfg, entropy, 30)
    classes = Counter(tr.agent.cls for tr in trs)
    assert (warm, len(trs), len(ego.steps)) == (50, 109, 82)
    assert classes == {"pedestrian": 68, "vehicle": 40, "cyclist": 1}
    assert sum(tr.agent.route is None for tr in trs) == 21
    assert ego.s[-1] == pytest.approx(29.934368262319285, rel=1e-9)
    assert ego.v[-1] == pytest.approx(3.5143106301331906, rel=1e-9)
    assert sum(tr.s[-1] for tr in trs) == pytest.approx(1801.2795968220157, rel=1e-9)
    assert _digest(trs, ego) == PINNED_DIGEST


def test_polyline_table_is_numpy_interp_bit_for_bit():
    rng = np.random.default_rng(7)
    xp, fp = [], []
    for _ in range(60):
        n = int(rng.integers(1, 40))
        steps = rng.random(n - 1) * rng.choice([0.0, 0.5, 1.0], n - 1)  # repeated samples too
        xp.append(np.concatenate([[0.0], np.cumsum(steps)]))
        fp.append(rng.normal(size=n) * 50)
    table = PolylineTable(xp, {"f": fp})
    rows = rng.integers(0, len(xp), 4000)
    x = np.array(
        [
            rng.choice(
                [
                    xp[r][rng.integers(len(xp[r]))],  # on a sample
                    np.nextafter(xp[r][rng.integers(len(xp[r]))], np.inf),
                    rng.uniform(-1.0, xp[r][-1] + 1.0),  # beyond both ends too
                ]
            )
            for r in rows
        ]
    )
    (got,) = table.interp(rows, x, "f")
    want = np.array([np.interp(v, xp[r], fp[r]) for v, r in zip(x, rows, strict=True)])
    assert np.array_equal(got.view(np.int64), want.view(np.int64))


def test_trajectory_table_is_each_trajectory_bit_for_bit(sim):
    _, _, trs, ego, _ = sim
    allt = [ego, *trs]
    table = TrajectoryTable(allt)
    rng = np.random.default_rng(3)
    rows = rng.integers(0, len(allt), 500)
    steps = np.array([allt[r].steps[0] + rng.uniform(-2.0, len(allt[r].steps) + 1.0) for r in rows])
    state, pose = table.state_at(rows, steps), table.pose_at(rows, steps)
    for i, (r, st) in enumerate(zip(rows, steps, strict=True)):
        want_state = allt[r].state_at(float(st))
        want_pose = allt[r].pose_at(float(st))
        assert [float(v[i]) for v in state[1:]] == [float(v) for v in want_state[1:]]
        assert [float(v[i]) for v in pose[1:]] == [float(v) for v in want_pose[1:]]
        assert bool(state.present[i]) == bool(want_state.present)
