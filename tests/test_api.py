"""The Python API a user finds in the README: ``import era``, ``era.load``, the env's dict to ``act``."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_example() -> str:
    """The first Python block of the README's "Python API" section."""
    section = re.search(r"^##+ Python API\s*$(.*?)(?=^## |\Z)", README.read_text(encoding="utf-8"), re.M | re.S)
    block = section and re.search(r"```python\n(.*?)```", section.group(1), re.S)
    assert block, "the README has no Python API example"
    return block.group(1)


def test_the_readme_example_runs(tiny_checkpoint, capsys):
    code = readme_example()
    assert "era.load(" in code and "era/UAVAvoid-v0" in code
    assert len([line for line in code.strip().splitlines() if line.strip()]) <= 12
    code, n = re.subn(r'era\.load\("runs/demo/[^"]+"\)', f"era.load({str(tiny_checkpoint[0])!r})", code)
    assert n == 1  # the example loads a checkpoint the demo writes
    code = code.replace('spawner="medium")', 'spawner="medium", max_steps=150)')  # a short flight for the test
    exec(compile(code, "README: Python API", "exec"), {})
    assert re.search(r"goal distance \d+\.\d m", capsys.readouterr().out)


def test_import_era_is_light_and_registers_the_env():
    code = ("import sys, era, gymnasium; "
            "assert 'era/UAVAvoid-v0' in gymnasium.registry; "
            "heavy = [m for m in ('torch', 'faiss', 'stable_baselines3', 'matplotlib') if m in sys.modules]; "
            "assert not heavy, heavy; print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_load_gives_the_failsafe_wrapped_era_controller(tiny_checkpoint):
    import era
    from era.controllers.era import ERAController
    from era.controllers.failsafe import Failsafe
    from era.errors import DataFormatError, InputError

    c = era.load(tiny_checkpoint[0])
    assert isinstance(c, Failsafe) and isinstance(c.controller, ERAController) and c.name == "era"
    bare = era.load(tiny_checkpoint[0], method="era-nocws", failsafe=False)
    assert isinstance(bare, ERAController) and bare.config.cws is False
    with pytest.raises(InputError, match="method"):
        era.load(tiny_checkpoint[0], method="vpf")
    with pytest.raises(DataFormatError):
        era.load(tiny_checkpoint[0].parent / "missing")


@pytest.mark.parametrize("name", ["era", "vpf", "era-nofilter", "oracle"])
def test_act_takes_the_env_dict_and_an_observation_alike(name, tiny_checkpoint):
    import gymnasium as gym

    import era
    from era.controllers.failsafe import Failsafe
    from era.controllers.registry import make_controller

    env = gym.make("era/UAVAvoid-v0", spawner="extreme")
    obs, _ = env.reset(seed=1)
    for _ in range(30):  # until something is in range
        if obs["mask"].any():
            break
        obs, *_ = env.step(np.zeros(3, np.float32))
    as_obs = era.as_observation(obs)
    assert as_obs.batch_size == 1 and as_obs.mask.sum() == obs["mask"].sum()
    for ctrl in (make_controller(name, checkpoint=str(tiny_checkpoint[0])),
                 Failsafe(make_controller(name, checkpoint=str(tiny_checkpoint[0])))):
        ctrl.reset(seed=0)
        a = ctrl.act(obs)
        ctrl.reset(seed=0)
        b = ctrl.act(as_obs)
        assert a.shape == (1, 3) and np.allclose(a, b)
        cmd, trace = ctrl.act_with_trace(obs)
        assert np.allclose(cmd, a) and len(trace) == 1
        if isinstance(ctrl, Failsafe):
            assert ctrl.stats()["failsafe_steps"] == 0  # the dict is a clean observation, not a bad one


def test_a_bad_dict_names_the_field():
    import era
    from era.errors import InputError

    with pytest.raises(InputError, match="mask"):
        era.as_observation({"events": np.zeros((3, 13))})
    with pytest.raises(InputError, match="observation"):
        era.as_observation(np.zeros(118))
    good = {"events": np.zeros((2, 13)), "mask": np.zeros(2), "ego_velocity": np.zeros(3), "goal_delta": np.ones(3)}
    with pytest.raises(InputError, match="mask"):
        era.as_observation({**good, "mask": np.array([0.5, 0.0])})
    with pytest.raises(InputError, match="ego_velocity"):
        era.as_observation({**good, "ego_velocity": np.array([np.nan, 0, 0])})


@pytest.mark.parametrize("mode", ["rgb_array", "human"])
def test_the_env_renders(mode, monkeypatch):
    import gymnasium as gym
    import matplotlib

    import era  # noqa: F401

    matplotlib.use("Agg")  # "human" without a display: drawn, not shown
    env = gym.make("era/UAVAvoid-v0", spawner="medium", render_mode=mode)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.array([3.0, 0.0, 0.0], np.float32))
    frame = env.render()
    if mode == "rgb_array":
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        assert frame.std() > 5 and frame.shape[0] > 100
    else:
        assert frame is None
    env.close()


def test_an_unknown_render_mode_is_refused():
    import gymnasium as gym

    import era  # noqa: F401
    from era.errors import ConfigError

    with pytest.raises(ConfigError, match="render_mode"):
        gym.make("era/UAVAvoid-v0", render_mode="ascii").unwrapped
