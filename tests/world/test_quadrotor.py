"""The quadrotor ego: limits, determinism, the world hook, and a comparison with RotorPy's cmd_vel."""

from pathlib import Path

import numpy as np
import pytest

from era.config import ConfigError
from era.world.config import GRAVITY, QuadrotorConfig, WorldConfig
from era.world.quadrotor import Quadrotor
from era.world.sim import World

#: The velocity steps flown through both simulators: (from time (s), command (m/s)).
STEPS = ((0.0, (0.0, 0.0, 0.0)), (0.5, (3.0, 0.0, 0.0)), (3.0, (3.0, 0.0, 1.0)), (5.0, (0.0, 0.0, 0.0)))
DURATION = 7.0
DT = 0.01


def command_at(t: float) -> np.ndarray:
    cmd = STEPS[0][1]
    for t0, c in STEPS:
        if t >= t0 - 1e-12:
            cmd = c
    return np.asarray(cmd, float)


def fly_era(cfg: QuadrotorConfig, dt: float = DT) -> tuple[np.ndarray, np.ndarray]:
    q = Quadrotor(cfg, dt, 1)
    q.reset(np.random.default_rng(0))
    pos, vel = np.zeros((1, 3)), np.zeros((1, 3))
    ts = np.arange(0.0, DURATION, dt)
    out = np.empty((len(ts), 3))
    for i, t in enumerate(ts):
        q.step(pos, vel, command_at(t)[None])
        out[i] = vel[0]
    return ts + dt, out


def fly_rotorpy() -> tuple[np.ndarray, np.ndarray]:
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    hover = np.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
    state = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
             "wind": np.zeros(3), "rotor_speeds": np.full(4, hover)}
    vehicle = Multirotor(quad_params, initial_state=state, control_abstraction="cmd_vel", aero=True)
    ts = np.arange(0.0, DURATION, DT)
    out = np.empty((len(ts), 3))
    for i, t in enumerate(ts):
        state = vehicle.step(state, {"cmd_v": command_at(t)}, DT)
        out[i] = state["v"]
    return ts + DT, out


#: Our model configured as RotorPy's Hummingbird in cmd_vel mode: P-only velocity loop (k_v = 10),
#: the attitude loop's dominant time constant (kd_att / kp_att = 0.12 s), its motors' (tau_m = 0.005 s),
#: the rotor drag at hover (4·k_d·ω_hover / m ≈ 0.45 1/s) and induced inflow (4·k_z·ω_hover / m ≈ 0.87 1/s),
#: its thrust limit (4·k_eta·ω_max² / (m g) ≈ 10) and no tilt limit.
ROTORPY_LIKE = QuadrotorConfig(kp_xy=10.0, ki_xy=0.0, kp_z=10.0, ki_z=0.0, attitude_tau=0.12, thrust_tau=0.005,
                               drag=0.45, drag_z=0.87, thrust_to_weight=10.0, tilt_max_deg=85.0, substeps=1)


def rise_time(ts: np.ndarray, v: np.ndarray, t0: float, target: float) -> float:
    """10 → 90 % rise time (s) of a step of ``target`` starting at ``t0``."""
    after = ts >= t0
    t10 = ts[after][np.argmax(v[after] >= 0.1 * target)]
    t90 = ts[after][np.argmax(v[after] >= 0.9 * target)]
    return float(t90 - t10)


def response_numbers(ts, v) -> dict[str, float]:
    return {"rise_x": rise_time(ts, v[:, 0], 0.5, 3.0), "rise_z": rise_time(ts, v[:, 2], 3.0, 1.0),
            "vx_ss": float(v[(ts > 2.5) & (ts < 3.0), 0].mean()), "vz_ss": float(v[(ts > 4.5) & (ts < 5.0), 2].mean())}


def test_hover_holds_and_limits_hold():
    q = Quadrotor(QuadrotorConfig(), 0.05, 4)
    q.reset(np.random.default_rng(0))
    pos, vel = np.zeros((4, 3)), np.zeros((4, 3))
    for _ in range(20):
        q.step(pos, vel, np.zeros((4, 3)))
    assert np.abs(vel).max() < 1e-9 and np.abs(pos).max() < 1e-9
    cfg = QuadrotorConfig()
    for _ in range(40):  # a violent command: tilt and thrust stay inside their limits
        q.step(pos, vel, np.tile([50.0, 0.0, -50.0], (4, 1)))
        assert (q.tilt_deg <= cfg.tilt_max_deg + 1e-6).all()
        assert (np.linalg.norm(q.thrust, axis=1) <= cfg.thrust_to_weight * GRAVITY + 1e-6).all()
        assert (q.thrust[:, 2] >= cfg.min_thrust_to_weight * GRAVITY - 1e-6).all()


def test_tracks_velocity_steps_with_the_default_loop():
    ts, v = fly_era(QuadrotorConfig(), 0.05)
    n = response_numbers(ts, v)
    assert abs(n["vx_ss"] - 3.0) < 0.15 and abs(n["vz_ss"] - 1.0) < 0.05
    assert 0.2 < n["rise_x"] < 2.0


def test_world_hook_and_seeded_gusts():
    cfg = WorldConfig(dynamics="quadrotor", quadrotor=QuadrotorConfig(gust_std=1.0))

    def run(seed):
        w = World(cfg, 3)
        w.reset(np.random.default_rng(seed))
        for _ in range(40):
            w.step(np.tile([2.0, 0.0, 0.0], (3, 1)))
        return w.state.ego_pos.copy()

    a, b = run(0), run(0)
    assert np.array_equal(a, b) and not np.array_equal(a, run(1))
    assert len(np.unique(a[:, 1])) == 3  # each environment its own gusts
    point = World(WorldConfig(), 1)
    point.reset(np.random.default_rng(0))
    assert point.quadrotor is None


def test_bench_world_measures_dynamics_and_perception():
    from era.eval.perf.world_speed import measure

    r = measure(4, intruders=5, steps=5, dynamics="quadrotor", perception="degraded")
    assert r.dynamics == "quadrotor" and r.perception == "degraded"
    assert r.world_steps_per_s > 0 and r.with_events_steps_per_s > 0


def test_config_names_the_field():
    with pytest.raises(ConfigError, match="thrust_to_weight"):
        QuadrotorConfig(thrust_to_weight=0.9)
    with pytest.raises(ConfigError, match="dynamics"):
        WorldConfig(dynamics="helicopter")


def test_matches_rotorpy_cmd_vel():
    pytest.importorskip("rotorpy", reason="rotorpy (the test extra) is not installed: pip install rotorpy")
    ts, ours = fly_era(ROTORPY_LIKE)
    tr, theirs = fly_rotorpy()
    a, b = response_numbers(ts, ours), response_numbers(tr, theirs)
    assert abs(a["rise_x"] - b["rise_x"]) <= 0.25 * b["rise_x"] + 0.02
    assert abs(a["rise_z"] - b["rise_z"]) <= 0.25 * b["rise_z"] + 0.02
    assert abs(a["vx_ss"] - b["vx_ss"]) < 0.1 and abs(a["vz_ss"] - b["vz_ss"]) < 0.05
    assert np.sqrt(np.mean((ours - theirs) ** 2)) < 0.15


def write_comparison_figure(path: Path) -> dict[str, dict[str, float]]:
    """docs/quadrotor_vs_rotorpy.png: the velocity steps through RotorPy, our RotorPy-like model and
    our default (PX4-like) model. Returns the response numbers of each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr, theirs = fly_rotorpy()
    ts, ours = fly_era(ROTORPY_LIKE)
    tp, px4 = fly_era(QuadrotorConfig(), 0.05)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
    for ax, k, name in ((axes[0], 0, "v_x"), (axes[1], 2, "v_z")):
        ax.step([t for t, _ in STEPS] + [DURATION], [c[k] for _, c in STEPS] + [STEPS[-1][1][k]], where="post",
                color="k", lw=1, ls=":", label="command")
        ax.plot(tr, theirs[:, k], label="RotorPy 3.0 Hummingbird, cmd_vel")
        ax.plot(ts, ours[:, k], ls="--", label="ERA quadrotor, RotorPy-like gains")
        ax.plot(tp, px4[:, k], ls="-.", label="ERA quadrotor, default (PX4-like) gains")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{name} (m/s)")
        ax.set_title(f"{name} response to velocity steps")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower center")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return {"rotorpy": response_numbers(tr, theirs), "era_rotorpy_like": response_numbers(ts, ours),
            "era_default": response_numbers(tp, px4),
            "rms_rotorpy_like_vs_rotorpy": float(np.sqrt(np.mean((ours - theirs) ** 2)))}


if __name__ == "__main__":  # python tests/world/test_quadrotor.py: rewrite the figure, print the numbers
    import json

    print(json.dumps(write_comparison_figure(Path(__file__).resolve().parents[2] / "docs" / "quadrotor_vs_rotorpy.png"),
                     indent=1))
