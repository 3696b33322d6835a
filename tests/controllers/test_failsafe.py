"""The flight-loop failsafe: whatever it is given, a finite command within v_max and no exception;
every trigger flagged and counted; a clean batch flies exactly as the bare controller would."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from era.codes import EVENT_DIM, EVENT_TYPES, MAX_MAGNITUDE
from era.controllers.base import Controller
from era.controllers.config import FailsafeConfig
from era.controllers.failsafe import Failsafe
from era.controllers.registry import CONTROLLERS, make_controller
from era.controllers.vpf import VPFController
from era.errors import ConfigError, InputError
from era.eval.config import BenchConfig
from era.eval.metrics import block_row, episode_metrics
from era.eval.protocol import run_benchmark
from era.world.config import VPFConfig, WorldConfig
from era.world.events import Observation, make_observation
from era.world.rollout import run_episode
from era.world.sim import World
from era.world.spawners.curriculum import CurriculumSpawner
from utils import curriculum_observations

CFG = FailsafeConfig()
V_MAX = 5.0


class Clock:
    """A clock the test moves by hand (s)."""

    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class Faulty(Controller):
    """The VPF, misbehaving on demand: it raises, or returns NaN/inf/over-speed rows or no usable array."""

    name = "faulty"
    ROW_MODES = ("nan", "inf", "overspeed", "barely-over")
    ALL_MODES = ("raise", "shape", "none", "strings")

    def __init__(self, seed: int = 0):
        self.vpf = VPFController()
        self.mode = "ok"
        self.rng = np.random.default_rng(seed)
        self.bad_rows = np.zeros(0, bool)

    def _act(self, obs):
        cmd = self.vpf.act(obs).copy()
        n = len(cmd)
        self.bad_rows = np.full(n, self.mode in self.ALL_MODES)
        if self.mode == "raise":
            raise RuntimeError("boom")
        if self.mode == "shape":
            return cmd[:, :2]
        if self.mode == "none":
            return None
        if self.mode == "strings":
            return np.full((n, 3), "x")
        if self.mode in self.ROW_MODES:
            self.bad_rows = self.rng.random(n) < 0.5
            value = {"nan": np.nan, "inf": -np.inf, "overspeed": 10.0, "barely-over": V_MAX * (1 + 1e-6) / np.sqrt(3)}
            cmd[self.bad_rows] = value[self.mode]
        return cmd

    def expected(self) -> list:
        """The flag each row of the last call should get."""
        if self.mode == "raise":
            return ["error"] * len(self.bad_rows)
        return ["bad_command" if bad else None for bad in self.bad_rows]


def scene(B=3, K=2, seed=0):
    """A clean batch: each row one drone 2-4 m ahead, the goal 10 m away."""
    rng = np.random.default_rng(seed)
    ev = np.zeros((B, K, EVENT_DIM))
    mk = np.zeros((B, K), bool)
    mk[:, 0] = True
    ev[:, 0, 1:4] = rng.uniform(2, 4, (B, 3))
    ev[:, 0, 4:7] = rng.uniform(-1, 1, (B, 3))
    ego = rng.uniform(-1, 1, (B, 3))
    goal = np.tile([10.0, 0.0, 0.0], (B, 1))
    ev[:, 0, 7:10], ev[:, 0, 10:13] = ego, goal
    return make_observation(ev, mk, ego, goal)


def with_nan(obs, row, column=2):
    ev = obs.events.copy()
    ev[row, 0, column] = np.nan
    return Observation(ev, obs.mask, obs.ego_velocity, obs.goal_delta)


def flags(traces):
    return [t["failsafe"] for t in traces]


def actions(traces):
    return [t["safe_action"] for t in traces]


def check_command(cmd, B, v_max=V_MAX):
    assert isinstance(cmd, np.ndarray) and cmd.shape == (B, 3) and cmd.dtype == np.float64
    assert np.isfinite(cmd).all()
    assert (np.linalg.norm(cmd, axis=1) <= v_max * (1 + 1e-9)).all()


# -- pass-through ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def obs_batches():
    return curriculum_observations(steps=12)


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_a_clean_batch_passes_through_bit_for_bit(name, obs_batches, controller_options):
    bare = make_controller(name, **controller_options(name))
    safe = Failsafe(make_controller(name, **controller_options(name)))
    assert safe.name == bare.name == name and safe.v_max == bare.v_max
    assert safe.row_fields() == bare.row_fields()  # bank_size, refinement_episodes: the wrapped controller's
    for traced in (False, True):
        bare.reset(seed=3, batch_size=6)
        expected = [bare.act_with_trace(o) if traced else (bare.act(o), None) for o in obs_batches]
        safe.reset(seed=3, batch_size=6)
        for o, (cmd, trace) in zip(obs_batches, expected):
            if traced:
                got, got_trace = safe.act_with_trace(o)
                assert flags(got_trace) == [None] * 6 and actions(got_trace) == [None] * 6
                assert [{k: v for k, v in t.items() if k not in ("failsafe", "safe_action")} for t in got_trace] == trace
            else:
                got = safe.act(o)
            np.testing.assert_array_equal(got, cmd)  # bit for bit
        stats = safe.stats()
        assert {k: stats[k] for k in bare.stats()} == bare.stats()
        assert stats["failsafe_decisions"] == 6 * len(obs_batches) and stats["failsafe_steps"] == 0


# -- each trigger ------------------------------------------------------------------------


def test_one_bad_row_does_not_ground_the_others():
    obs = scene(B=3)
    safe = Failsafe(VPFController(), clock=Clock())
    safe.reset(0, 3)
    cmd, traces = safe.act_with_trace(with_nan(obs, 1))
    clean = VPFController().act(obs)
    np.testing.assert_array_equal(cmd[[0, 2]], clean[[0, 2]])
    np.testing.assert_array_equal(cmd[1], 0.0)  # nothing good seen yet in row 1: brake
    assert flags(traces) == [None, "invalid", None] and actions(traces) == [None, "brake", None]
    assert "non-finite value at [env 1, event 0, column 2]" in traces[1]["reason"]
    s = safe.stats()
    assert s["failsafe_invalid"] == s["failsafe_steps"] == s["failsafe_brake"] == 1 and s["failsafe_decisions"] == 3


@pytest.mark.parametrize("corrupt, message", [
    (lambda ev, mk, ego, goal: ev.__setitem__((1, 0, 5), np.inf), "non-finite"),
    (lambda ev, mk, ego, goal: ev.__setitem__((1, 0, 1), 2 * MAX_MAGNITUDE), "exceeds"),
    (lambda ev, mk, ego, goal: ego.__setitem__((1, 0), -np.inf), "ego_velocity: contains NaN or inf"),
    (lambda ev, mk, ego, goal: goal.__setitem__((1, 2), 1e300), "goal_delta"),
    (lambda ev, mk, ego, goal: ev.__setitem__((1, 1, 3), 1.0), "masked out but holds non-zero data"),
    (lambda ev, mk, ego, goal: ev.__setitem__((1, 0, 0), 7.0), "type code"),
])
def test_each_kind_of_invalid_row_is_flagged_with_make_observations_reason(corrupt, message):
    obs = scene(B=3)
    ev, mk, ego, goal = obs.events.copy(), obs.mask.copy(), obs.ego_velocity.copy(), obs.goal_delta.copy()
    corrupt(ev, mk, ego, goal)
    safe = Failsafe(VPFController())
    safe.reset(0, 3)
    cmd, traces = safe.act_with_trace(Observation(ev, mk, ego, goal))
    check_command(cmd, 3)
    assert flags(traces) == [None, "invalid", None] and message in traces[1]["reason"]


def test_a_bad_row_flies_on_its_last_good_observation_until_that_is_too_old():
    clock = Clock(10.0)
    first, later = scene(B=2, seed=1), scene(B=2, seed=2)
    safe = Failsafe(VPFController(), clock=clock)
    safe.reset(0, 2)
    safe.act(first)
    clock.t = 10.0 + CFG.last_good_max_age_s - 0.01
    cmd, traces = safe.act_with_trace(with_nan(later, 0))
    assert flags(traces) == ["invalid", None] and actions(traces) == ["vpf-last-good", None]
    np.testing.assert_array_equal(cmd[0], VPFController().act(first)[0])  # the teacher on row 0's last good
    np.testing.assert_array_equal(cmd[1], VPFController().act(later)[1])
    assert traces[0]["last_good_age_s"] == pytest.approx(CFG.last_good_max_age_s - 0.01)
    clock.t = 10.0 + CFG.last_good_max_age_s + 0.01  # row 0's memory is too old now; row 1's is fresh
    cmd, traces = safe.act_with_trace(with_nan(with_nan(later, 0), 1))
    assert actions(traces) == ["brake", "vpf-last-good"]
    np.testing.assert_array_equal(cmd[0], 0.0)
    np.testing.assert_array_equal(cmd[1], VPFController().act(later)[1])
    s = safe.stats()
    assert (s["failsafe_invalid"], s["failsafe_vpf_last_good"], s["failsafe_brake"]) == (3, 2, 1)


def test_without_a_hold_time_the_failsafe_brakes_at_once():
    clock = Clock()
    safe = Failsafe(VPFController(), FailsafeConfig(last_good_max_age_s=0.0), clock=clock)
    safe.reset(0, 1)
    safe.act(scene(B=1))
    clock.t += 0.05
    cmd, traces = safe.act_with_trace(None)
    assert actions(traces) == ["brake"] and not cmd.any()


def test_stale_and_future_stamps_are_stale_per_row():
    clock = Clock(50.0)
    obs = scene(B=4)
    safe = Failsafe(VPFController(), clock=clock)
    safe.reset(0, 4)
    ages = np.array([0.0, CFG.max_age_s * 0.9, CFG.max_age_s * 2, -CFG.max_age_s * 2])
    cmd, traces = safe.act_with_trace(obs, stamp=clock.t - ages)
    assert flags(traces) == [None, None, "stale", "stale"] and actions(traces)[2:] == ["brake", "brake"]
    assert traces[2]["age_s"] == pytest.approx(ages[2]) and "max_age_s" in traces[2]["reason"]
    np.testing.assert_array_equal(cmd[:2], VPFController().act(obs)[:2])
    clock.t += 0.05  # a scalar stamp for the whole batch, now too old: the fresh rows' memory serves
    cmd, traces = safe.act_with_trace(obs, stamp=clock.t - 1.0)
    assert flags(traces) == ["stale"] * 4 and actions(traces) == ["vpf-last-good"] * 2 + ["brake"] * 2
    assert safe.stats()["failsafe_stale"] == 6


@pytest.mark.parametrize("stamp", [np.nan, np.inf, "soon", {}, [1.0, 2.0], np.zeros((4, 1)), object()])
def test_an_unreadable_stamp_makes_every_valid_row_stale(stamp):
    safe = Failsafe(VPFController(), clock=Clock())
    safe.reset(0, 4)
    cmd, traces = safe.act_with_trace(with_nan(scene(B=4), 3), stamp=stamp)
    check_command(cmd, 4)
    assert flags(traces) == ["stale"] * 3 + ["invalid"]


def test_a_broken_clock_stales_stamped_rows_and_never_serves_memory():
    def clock():
        raise OSError("no time")

    safe = Failsafe(VPFController(), clock=clock)
    safe.reset(0, 2)
    obs = scene(B=2)
    np.testing.assert_array_equal(safe.act(obs), VPFController().act(obs))  # unstamped: fresh
    cmd, traces = safe.act_with_trace(with_nan(obs, 0), stamp=1.0)
    assert flags(traces) == ["invalid", "stale"] and actions(traces) == ["brake", "brake"] and not cmd.any()


def test_a_controller_that_raises_is_replaced_by_the_teacher_on_the_current_observation():
    faulty = Faulty()
    faulty.mode = "raise"
    safe = Failsafe(faulty)
    safe.reset(0, 3)
    obs = with_nan(scene(B=3), 2)
    cmd, traces = safe.act_with_trace(obs)
    assert flags(traces) == ["error", "error", "invalid"] and actions(traces) == ["vpf", "vpf", "brake"]
    assert traces[0]["reason"] == "RuntimeError: boom"
    np.testing.assert_allclose(cmd[:2], VPFController().act(scene(B=3))[:2], rtol=1e-12)
    np.testing.assert_array_equal(safe.act(obs), cmd)  # act and act_with_trace agree
    s = safe.stats()
    assert (s["failsafe_error"], s["failsafe_vpf"], s["failsafe_invalid"], s["failsafe_steps"]) == (4, 4, 2, 6)


@pytest.mark.parametrize("mode", Faulty.ROW_MODES + ("shape", "none", "strings"))
def test_bad_commands_are_replaced_row_by_row(mode):
    faulty = Faulty(seed=4)
    faulty.mode = mode
    safe = Failsafe(faulty)
    safe.reset(0, 8)
    obs = scene(B=8)
    cmd, traces = safe.act_with_trace(obs)
    check_command(cmd, 8)
    expected = faulty.expected()
    assert any(expected) and flags(traces) == expected
    bad = np.array([f is not None for f in expected])
    teacher = VPFController().act(obs)
    np.testing.assert_array_equal(cmd[~bad], teacher[~bad])
    np.testing.assert_allclose(cmd[bad], teacher[bad], rtol=1e-12)
    assert safe.stats()["failsafe_bad_command"] == safe.stats()["failsafe_vpf"] == bad.sum()


def test_a_valid_command_at_the_speed_limit_is_not_bad():
    class AtTheLimit(Faulty):
        def act(self, obs):
            return np.tile([V_MAX, 0.0, 0.0], (obs.batch_size, 1))

    safe = Failsafe(AtTheLimit())
    safe.reset(0, 2)
    _, traces = safe.act_with_trace(scene(B=2))
    assert flags(traces) == [None, None]


def _ragged():
    return Observation([np.zeros((1, 13)), np.zeros((2, 13))], np.ones((2, 1), bool), np.zeros((2, 3)), np.ones((2, 3)))


GARBAGE = {
    "None": lambda o: None,
    "dict": lambda o: {"events": o.events},
    "string": lambda o: "observation",
    "number": lambda o: 3.5,
    "list": lambda o: [o.events, o.mask],
    "fields None": lambda o: Observation(None, None, None, None),
    "fields scalars": lambda o: Observation(1.0, True, 0.0, 0.0),
    "events width 12": lambda o: Observation(o.events[..., :12], o.mask, o.ego_velocity, o.goal_delta),
    "events 2-d": lambda o: Observation(o.events[:, 0], o.mask, o.ego_velocity, o.goal_delta),
    "mask shape": lambda o: Observation(o.events, o.mask[:, :1], o.ego_velocity, o.goal_delta),
    "mask values": lambda o: Observation(o.events, o.mask * 2, o.ego_velocity, o.goal_delta),
    "ego shape": lambda o: Observation(o.events, o.mask, o.ego_velocity[:, :2], o.goal_delta),
    "goal transposed": lambda o: Observation(o.events, o.mask, o.ego_velocity, o.goal_delta.T),
    "another batch size": lambda o: scene(B=3),
    "empty batch": lambda o: scene(B=0),
    "text events": lambda o: Observation(o.events.astype(str).astype(object) + "x", o.mask, o.ego_velocity, o.goal_delta),
    "object events": lambda o: Observation(np.where(o.events == 0, None, o.events), o.mask, o.ego_velocity, o.goal_delta),
    "ragged events": lambda o: _ragged(),
}


@pytest.mark.parametrize("kind", list(GARBAGE))
def test_garbage_never_raises_and_brakes_every_row(kind):
    safe = Failsafe(VPFController())
    safe.reset(0, 2)
    obs = GARBAGE[kind](scene(B=2))
    cmd, traces = safe.act_with_trace(obs)
    check_command(cmd, 2)
    assert not cmd.any() and flags(traces) == ["invalid", "invalid"] and actions(traces) == ["brake", "brake"]
    assert all(isinstance(t["reason"], str) and t["reason"] for t in traces)
    check_command(safe.act(obs), 2)
    assert safe.stats()["failsafe_invalid"] == 4


def test_before_any_reset_the_batch_size_is_the_first_observations():
    safe = Failsafe(VPFController())
    obs = scene(B=4)
    np.testing.assert_array_equal(safe.act(obs), VPFController().act(obs))
    assert safe.batch_size == 4
    check_command(Failsafe(VPFController()).act(None), 1)


def test_stats_merge_the_wrapped_counters(tiny_checkpoint):
    from era.controllers.era import ERAController

    safe = Failsafe(ERAController(tiny_checkpoint[1]))
    safe.reset(0, 3)
    safe.act(with_nan(scene(B=3), 0))
    s = safe.stats()
    assert s["decisions"] == 2  # ERA decided the two clean rows only
    assert s["failsafe_decisions"] == 3 and s["failsafe_steps"] == s["failsafe_invalid"] == 1
    assert safe.row_fields()["bank_size"] == len(tiny_checkpoint[1].bank) and not safe.privileged


def test_a_privileged_controller_still_sees_the_truth():
    class Seer(Faulty):
        privileged = True
        seen = None

        def see(self, truth):
            self.seen = truth

    inner = Seer()
    safe = Failsafe(inner)
    assert safe.privileged
    safe.see("truth")
    assert inner.seen == "truth"


def test_an_episode_with_a_dead_controller_is_flown_by_the_teacher():
    faulty = Faulty()
    faulty.mode = "raise"
    safe = Failsafe(faulty)
    rec = run_episode(World(WorldConfig(), 1, CurriculumSpawner()), safe, seed=1, max_steps=40)
    assert rec.steps == 40 and np.isfinite(rec.commands).all()
    s = safe.stats()
    assert s["failsafe_error"] == s["failsafe_vpf"] == s["failsafe_steps"] == s["failsafe_decisions"] == 40


# -- configuration and the benchmark -----------------------------------------------------


@pytest.mark.parametrize("field, value", [
    ("max_age_s", 0.0), ("max_age_s", np.nan), ("last_good_max_age_s", -1.0), ("speed_tolerance", np.inf),
    ("teacher", "vpf"),
])
def test_config_refuses_bad_values_by_name(field, value):
    with pytest.raises(ConfigError, match=field):
        FailsafeConfig(**{field: value})


def test_bench_config_failsafe_is_a_bool():
    assert BenchConfig().failsafe is False
    with pytest.raises(ConfigError, match="failsafe"):
        BenchConfig(failsafe="yes")


def test_wrapping_needs_a_controller():
    with pytest.raises(InputError, match="controller"):
        Failsafe("vpf")
    with pytest.raises(InputError, match="batch_size"):
        Failsafe(VPFController()).reset(0, 0)


def test_a_teacher_slower_than_the_controller_is_clipped_and_a_faster_one_too():
    faulty = Faulty()
    faulty.mode = "raise"
    safe = Failsafe(faulty, FailsafeConfig(teacher=VPFConfig(v_max=50.0, repulsion_gain=1e4)))
    safe.reset(0, 3)
    cmd = safe.act(scene(B=3))
    check_command(cmd, 3)


def test_the_benchmark_wraps_controllers_when_asked_and_rows_gain_a_failsafe_rate():
    cfg = BenchConfig(blocks=("medium",), episodes=2, max_steps=40, workers=1)
    plain = run_benchmark(["vpf"], cfg, progress=False)
    wrapped = run_benchmark(["vpf"], BenchConfig(blocks=("medium",), episodes=2, max_steps=40, workers=1,
                                                 failsafe=True), progress=False)
    (p,), (w,) = plain.rows, wrapped.rows
    assert p["failsafe_rate"] is None and w["failsafe_rate"] == 0.0
    skip = ("reaction_time_ms", "failsafe_rate")
    assert {k: v for k, v in w.items() if k not in skip} == {k: v for k, v in p.items() if k not in skip}
    steps = sum(e["steps"] for e in wrapped.episodes)
    assert sum(e["controller_stats"]["failsafe_decisions"] for e in wrapped.episodes) == steps


def test_failsafe_rate_pools_failsafe_steps_over_decisions():
    rec = run_episode(World(WorldConfig(), 1, None), VPFController(), seed=0, max_steps=5)
    a = episode_metrics(rec, 0.05, {"failsafe_steps": 1, "failsafe_decisions": 5})
    b = episode_metrics(rec, 0.05, {"failsafe_steps": 3, "failsafe_decisions": 5})
    assert block_row("vpf", "medium", [a, b])["failsafe_rate"] == pytest.approx(0.4)
    assert block_row("vpf", "medium", [episode_metrics(rec, 0.05)])["failsafe_rate"] is None


# -- the property: 10,000+ generated observations ----------------------------------------

SCALES = (0.0, 1e-9, 1e-3, 1.0, 30.0, 1e3, MAX_MAGNITUDE)
ROW_FAULTS = ("nan", "inf", "huge", "masked-data", "bad-type", "mask-value")
BATCH_FAULTS = ("none", "dict", "string", "width", "mask-shape", "ego-shape", "batch-size", "text", "object",
                "scalars")
AGES = (0.0, 0.03, 0.09, 0.2, 3.0, -0.05, -1.0)
HUGE = (10 * MAX_MAGNITUDE, 1e300, np.finfo(float).max)


def generate(rng, B, now):
    """One step of input: the observation (or garbage), its stamp, which rows are invalid, and the
    stamp's age per row as the failsafe computes it."""
    K = int(rng.integers(0, 9))
    ev = rng.uniform(-1, 1, (B, K, EVENT_DIM)) * rng.choice(SCALES)
    ev[..., 0] = rng.choice(EVENT_TYPES, (B, K))
    mk = rng.random((B, K)) < rng.choice((0.0, 0.5, 1.0))
    ev *= mk[..., None]
    ego = rng.uniform(-1, 1, (B, 3)) * rng.choice((0.0, 1.0, 5.0, 1e3))
    goal = rng.uniform(-1, 1, (B, 3)) * rng.choice((0.0, 0.5, 30.0, MAX_MAGNITUDE))
    invalid = np.zeros(B, bool)
    twos = []
    for b in np.flatnonzero(rng.random(B) < rng.choice((0.0, 0.1, 0.5, 1.0))):
        fault = rng.choice(ROW_FAULTS) if K else rng.choice(ROW_FAULTS[:3])
        invalid[b] = True
        k = int(rng.integers(0, K)) if K else 0
        if fault in ("nan", "inf", "huge"):
            value = {"nan": np.nan, "inf": rng.choice((np.inf, -np.inf)), "huge": rng.choice(HUGE) * rng.choice((-1, 1))}
            where = rng.choice(("events", "ego", "goal")) if K else rng.choice(("ego", "goal"))
            if where == "events":
                ev[b, k, rng.integers(0, EVENT_DIM)] = value[fault]
            else:
                (ego if where == "ego" else goal)[b, rng.integers(0, 3)] = value[fault]
        elif fault == "masked-data":
            mk[b, k] = False
            ev[b, k, rng.integers(1, EVENT_DIM)] = rng.choice((1e-9, 1.0, -3.0))
        elif fault == "bad-type":
            mk[b, k] = True
            ev[b, k, 0] = rng.choice((5.0, 0.5, -1.0, 2.5))
        else:
            twos.append((b, k))
    mask = mk
    if twos:
        mask = mk.astype(np.int64)
        for b, k in twos:
            mask[b, k] = 2
    obs = Observation(ev, mask, ego, goal)
    if rng.random() < 0.1:
        invalid[:] = True
        fault = rng.choice(BATCH_FAULTS)
        obs = {
            "none": lambda: None, "dict": lambda: {"events": ev}, "string": lambda: "obs",
            "width": lambda: Observation(ev[..., :12], mask, ego, goal),
            "mask-shape": lambda: Observation(ev, np.ones((B, K + 1), bool), ego, goal),
            "ego-shape": lambda: Observation(ev, mask, ego[:, :2], goal),
            "batch-size": lambda: Observation(np.concatenate([ev, ev]), np.concatenate([mask, mask]),
                                              np.concatenate([ego, ego]), np.concatenate([goal, goal])),
            "text": lambda: Observation(np.full((B, max(K, 1), EVENT_DIM), "x"), np.ones((B, max(K, 1)), bool), ego, goal),
            "object": lambda: Observation(np.full((B, max(K, 1), EVENT_DIM), None), np.ones((B, max(K, 1)), bool), ego,
                                          goal),
            "scalars": lambda: Observation(0.0, 0.0, 0.0, 0.0),
        }[fault]()
    kind = rng.choice(("none", "scalar", "rows", "garbage", "nan"))
    if kind == "none":
        return obs, None, invalid, np.zeros(B)
    if kind in ("garbage", "nan"):
        stamp = np.nan if kind == "nan" else [("soon",), {}, [now] * (B + 1), np.zeros((2, 2))][rng.integers(0, 4)]
        return obs, stamp, invalid, np.full(B, np.nan)
    stamp = now - (rng.choice(AGES) if kind == "scalar" else rng.choice(AGES, B))
    return obs, stamp, invalid, now - np.broadcast_to(stamp, (B,))


PROPERTY_CONTROLLERS = sorted(CONTROLLERS) + ["faulty"]
_COUNT: dict[str, int] = {}


def test_property_never_raises_always_bounded_and_counts_add_up(controller_options):
    controllers = {n: make_controller(n, **controller_options(n)) for n in sorted(CONTROLLERS)}
    _COUNT.clear()

    @settings(max_examples=500, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(name=st.sampled_from(PROPERTY_CONTROLLERS), seed=st.integers(0, 2**32 - 1),
           B=st.sampled_from((1, 3, 16, 20, 24)), T=st.integers(1, 4))
    def prop(name, seed, B, T):
        rng = np.random.default_rng(seed)
        if name == "mpc":
            B = min(B, 4)  # acados solves rows one by one: fewer of them
        inner = Faulty(seed) if name == "faulty" else controllers[name]
        clock = Clock(float(rng.uniform(0, 1e4)))
        safe = Failsafe(inner, clock=clock)
        safe.reset(seed=0, batch_size=B)
        last_good = np.full(B, -np.inf)
        tally = {k: 0 for k in safe.stats() if k.startswith("failsafe_")}
        for _ in range(T):
            clock.t += rng.choice((0.05, 0.05, 0.2, 1.0))
            obs, stamp, invalid, age = generate(rng, B, clock.t)
            if name == "faulty":
                inner.mode = rng.choice(("ok", "ok") + Faulty.ROW_MODES + Faulty.ALL_MODES)
            with np.errstate(invalid="ignore"):
                fresh = ~invalid & (np.abs(age) <= CFG.max_age_s)
            traced = rng.random() < 0.7
            cmd, traces = safe.act_with_trace(obs, stamp=stamp) if traced else (safe.act(obs, stamp=stamp), None)
            check_command(cmd, B, safe.v_max)
            want_flag = ["invalid" if bad else None if ok else "stale" for bad, ok in zip(invalid, fresh)]
            if fresh.any() and name == "faulty" and inner.mode != "ok":
                for b, f in zip(np.flatnonzero(fresh), inner.expected()):
                    want_flag[b] = f
            young = (clock.t - last_good) <= CFG.last_good_max_age_s
            want_action = [None if f is None else "vpf" if f in ("error", "bad_command")
                           else "vpf-last-good" if young[b] else "brake" for b, f in enumerate(want_flag)]
            last_good[fresh] = clock.t - age[fresh]
            if traced:
                assert flags(traces) == list(want_flag) and actions(traces) == list(want_action)
                assert all(t["controller"] == safe.name for t in traces)
            if name == "vpf" and fresh.any():  # clean rows fly the bare controller's command
                passed = fresh & np.array([f is None for f in want_flag])
                f = np.flatnonzero(fresh)
                sub = make_observation(obs.events[f], np.asarray(obs.mask)[f], obs.ego_velocity[f], obs.goal_delta[f])
                np.testing.assert_array_equal(cmd[passed], VPFController().act(sub)[passed[f]])
            np.testing.assert_array_equal(cmd[np.array([a == "brake" for a in want_action])], 0.0)
            tally["failsafe_decisions"] += B
            for flag, act in zip(want_flag, want_action):
                if flag is not None:
                    tally["failsafe_steps"] += 1
                    tally[f"failsafe_{flag}"] += 1
                    tally[f"failsafe_{act.replace('-', '_')}"] += 1
            _COUNT[name] = _COUNT.get(name, 0) + B
        stats = safe.stats()
        assert {k: stats[k] for k in tally} == tally
        assert stats["failsafe_steps"] == sum(stats[f"failsafe_{f}"] for f in ("invalid", "stale", "error", "bad_command"))
        assert stats["failsafe_steps"] == stats["failsafe_vpf_last_good"] + stats["failsafe_vpf"] + stats["failsafe_brake"]

    prop()
    print("failsafe property: observations per controller", _COUNT)
    assert sum(_COUNT.values()) >= 10_000, _COUNT
    assert set(_COUNT) == set(PROPERTY_CONTROLLERS), _COUNT
