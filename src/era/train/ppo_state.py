"""The resume state of a PPO run (``OUT/resume/``): what a killed :func:`era.train.ppo.train_ppo` goes on from.

``state.npz`` (an :mod:`era.artifacts.io` array file: kind, format version, content hash) holds
VecNormalize's statistics, the curriculum callback's state, the episode-info buffer and the RNG
states as arrays, with the config, its fingerprint, the step count, the learning curve so far and the
name and SHA-256 of the SB3 model it goes with (``model-STEPS.zip``: SB3's own ``model.save``,
policy, optimizer and counters). The model file is written first and ``state.npz`` renamed into
place after it, so a kill leaves the previous pair whole.

SB3's zip stores some fields with cloudpickle. ERA reads such a zip only when it is this run's own
file in its own output folder (its hash is in ``state.npz``), and even then unpickles nothing: every
pickled field is replaced through ``custom_objects`` (a zip holding any other pickled field is
refused), and the tensors load with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import random
import zipfile
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from era.artifacts.io import atomic_write, file_sha256, load_arrays, save_arrays
from era.config import to_dict
from era.errors import DataFormatError, InputError
from era.train.config import PPOConfig

KIND, VERSION = "era-ppo-resume", 1
#: The resume state's folder and file inside a PPO run's output folder.
RESUME_DIR, STATE_FILE = "resume", "state.npz"
#: The recent-success window of the curriculum (episodes).
RECENT_EPISODES = 10


def config_fingerprint(cfg: PPOConfig) -> str:
    """SHA-256 of the config's canonical JSON: a resume state goes on only under the config that wrote it."""
    return hashlib.sha256(json.dumps(to_dict(cfg), sort_keys=True).encode()).hexdigest()


def state_path(out: Path) -> Path:
    return out / RESUME_DIR / STATE_FILE


@dataclass(frozen=True, eq=False)
class ResumeState:
    """A PPO run at a rollout boundary (or finished): everything :func:`era.train.ppo.train_ppo` restores."""

    num_timesteps: int
    finished: bool
    next_eval: int
    next_ckpt: int
    curve: tuple[dict[str, Any], ...]
    """The learning-curve rows so far."""
    arrays: dict[str, np.ndarray]
    """VecNormalize statistics (``obs_*``, ``ret_*``), callback counters (``recent``, ``ep_steps``, ``ep_safe``),
    SB3's episode-info buffer (``info_r``, ``info_l``, ``info_t``) and RNG words (``rng_*``)."""
    rng: dict[str, Any]
    """The RNG states' scalar parts: numpy's position and cached Gaussian, Python's, the evaluation env's generator."""
    model_file: str = ""
    model_sha256: str = ""


# -- capture and restore ----------------------------------------------------------------------------------

def capture_rngs(eval_env) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Torch's, numpy's and Python's global RNG states and the evaluation env's generator (as arrays + JSON)."""
    import torch

    np_state = np.random.get_state(legacy=False)
    py_version, py_words, py_gauss = random.getstate()
    arrays = {"rng_torch": torch.get_rng_state().numpy().copy(), "rng_numpy": np.asarray(np_state["state"]["key"]),
              "rng_python": np.asarray(py_words, dtype=np.uint64)}
    scalars = {"numpy": {"pos": int(np_state["state"]["pos"]), "has_gauss": int(np_state["has_gauss"]),
                         "gauss": float(np_state["gauss"])},
               "python": {"version": py_version, "gauss_next": py_gauss},
               "eval_env": _eval_generator(eval_env).bit_generator.state}
    return arrays, scalars


def restore_rngs(state: ResumeState, eval_env) -> None:
    """Put every RNG :func:`capture_rngs` saved back where it was."""
    import torch

    a, s = state.arrays, state.rng
    torch.set_rng_state(torch.from_numpy(a["rng_torch"].copy()))
    np.random.set_state({"bit_generator": "MT19937", "state": {"key": a["rng_numpy"], "pos": s["numpy"]["pos"]},
                         "has_gauss": s["numpy"]["has_gauss"], "gauss": s["numpy"]["gauss"]})
    random.setstate((s["python"]["version"], tuple(int(w) for w in a["rng_python"]), s["python"]["gauss_next"]))
    _eval_generator(eval_env).bit_generator.state = s["eval_env"]


def _eval_generator(eval_env) -> np.random.Generator:
    """The evaluation environment's generator (every evaluation episode is drawn from it)."""
    return eval_env.venv.envs[0].unwrapped.np_random


def normalisation_arrays(venv) -> dict[str, np.ndarray]:
    """VecNormalize's observation and return statistics as arrays."""
    return {f"{k}_{f}": np.asarray(getattr(rms, f), dtype=np.float64)
            for k, rms in (("obs", venv.obs_rms), ("ret", venv.ret_rms)) for f in ("mean", "var", "count")}


def restore_normalisation(state: ResumeState, venv) -> None:
    """VecNormalize's statistics as the state saved them."""
    for k, rms in (("obs", venv.obs_rms), ("ret", venv.ret_rms)):
        rms.mean, rms.var = state.arrays[f"{k}_mean"].copy(), state.arrays[f"{k}_var"].copy()
        rms.count = float(state.arrays[f"{k}_count"])


def info_arrays(model) -> dict[str, np.ndarray]:
    """SB3's episode-info buffer (Monitor's reward, length, time of the last episodes) as arrays."""
    buf = list(model.ep_info_buffer or ())
    return {"info_r": np.array([e["r"] for e in buf], dtype=np.float64),
            "info_l": np.array([e["l"] for e in buf], dtype=np.int64),
            "info_t": np.array([e["t"] for e in buf], dtype=np.float64)}


def info_buffer(state: ResumeState, maxlen: int) -> deque:
    a = state.arrays
    return deque(({"r": float(r), "l": int(n), "t": float(t)} for r, n, t in zip(a["info_r"], a["info_l"], a["info_t"])),
                 maxlen=maxlen)


# -- files --------------------------------------------------------------------------------------------------

def write_state(out: Path, cfg: PPOConfig, state: ResumeState, model) -> Path:
    """Write ``model-STEPS.zip`` (SB3's ``model.save``), then ``state.npz`` naming it, then drop older zips
    and what killed writes left (temporaries are only ever renamed into place, never read)."""
    folder = out / RESUME_DIR
    name = f"model-{state.num_timesteps:012d}.zip"
    atomic_write(folder / name, lambda f: model.save(f))
    meta = {"config": to_dict(cfg), "fingerprint": config_fingerprint(cfg), "num_timesteps": state.num_timesteps,
            "finished": state.finished, "next_eval": state.next_eval, "next_ckpt": state.next_ckpt,
            "curve": list(state.curve), "rng": state.rng,
            "model": {"file": name, "sha256": file_sha256(folder / name)}}
    path = save_arrays(folder / STATE_FILE, KIND, VERSION, state.arrays, meta)
    for old in [*folder.glob("model-*.zip"), *folder.glob(".*.tmp")]:
        if old.name != name:
            old.unlink(missing_ok=True)
    return path


def read_state(out: Path, cfg: PPOConfig) -> ResumeState | None:
    """The resume state in ``out`` (None when there is none), whole and checked, or a clear refusal:
    a file that is not ERA's, damaged, of another format version or config, or whose model is missing."""
    path = state_path(out)
    if not path.exists():
        return None
    arrays, meta = load_arrays(path, KIND, VERSION)
    _check_config(path, meta, cfg)
    try:
        state = ResumeState(int(meta["num_timesteps"]), bool(meta["finished"]), int(meta["next_eval"]),
                            int(meta["next_ckpt"]), tuple(meta["curve"]), arrays, meta["rng"],
                            str(meta["model"]["file"]), str(meta["model"]["sha256"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise DataFormatError(f"{path}: malformed PPO resume state ({type(exc).__name__}: {exc})") from None
    _check_shapes(path, state, cfg)
    model = path.parent / state.model_file
    if Path(state.model_file).name != state.model_file or not model.is_file() or file_sha256(model) != state.model_sha256:
        raise DataFormatError(f"{model}: the PPO resume state's model is missing or does not match its hash")
    return state


def _check_config(path: Path, meta: dict[str, Any], cfg: PPOConfig) -> None:
    """Refuse a resume state written under another config, naming the fields that differ."""
    if meta.get("fingerprint") == config_fingerprint(cfg):
        return
    theirs, ours = meta.get("config") or {}, json.loads(json.dumps(to_dict(cfg)))
    diff = [f"{k} {theirs.get(k)!r} there, {v!r} here" for k, v in ours.items() if theirs.get(k) != v]
    raise InputError(f"{path}: a PPO run of another config ({'; '.join(diff) or 'fingerprint differs'}); "
                     "re-run with its settings, or start afresh (era train-ppo --force)")


def _check_shapes(path: Path, state: ResumeState, cfg: PPOConfig) -> None:
    """Refuse arrays of the wrong shape before anything is restored (never half loaded)."""
    from era.world.events import fixed_width_size

    a, w, n = state.arrays, fixed_width_size(cfg.nearest), cfg.n_envs
    want = {"obs_mean": (w,), "obs_var": (w,), "obs_count": (), "ret_mean": (), "ret_var": (), "ret_count": (),
            "ep_steps": (n,), "ep_safe": (n,), "rng_numpy": (624,), "rng_python": (625,)}
    for name, shape in want.items():
        if name not in a or a[name].shape != shape:
            found = a[name].shape if name in a else "missing"
            raise DataFormatError(f"{path}: PPO resume state array {name!r} is {found}, expected shape {shape}")
    for name in ("recent", "info_r", "info_l", "info_t", "rng_torch"):
        if name not in a or a[name].ndim != 1:
            raise DataFormatError(f"{path}: PPO resume state array {name!r} is missing or not one-dimensional")


def load_model(out: Path, state: ResumeState, venv, cfg: PPOConfig):
    """SB3's ``PPO.load`` of the state's own zip on ``venv``, unpickling nothing (see the module docstring).

    ``_last_obs`` gets a placeholder (``force_reset=False``: no reset here, which would move VecNormalize's
    statistics); the first rollout of the resumed run restarts the environments and sets it.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy

    path = out / RESUME_DIR / state.model_file
    custom = {"policy_class": ActorCriticPolicy, "observation_space": venv.observation_space,
              "action_space": venv.action_space, "rollout_buffer_class": None, "lr_schedule": None,
              "clip_range": inspect.signature(PPO).parameters["clip_range"].default,
              "_last_obs": np.zeros((cfg.n_envs, *venv.observation_space.shape), dtype=np.float32),
              "_last_episode_starts": np.ones(cfg.n_envs, dtype=bool), "_last_original_obs": None,
              "ep_info_buffer": deque(), "ep_success_buffer": deque()}
    unknown = sorted(_pickled_fields(path) - set(custom))
    if unknown:
        raise DataFormatError(f"{path}: holds pickled fields ERA does not replace ({', '.join(unknown)}); "
                              "refused rather than unpickled")
    try:
        model = PPO.load(path, env=venv, device="cpu", custom_objects=custom, force_reset=False)
    except Exception as exc:  # noqa: BLE001 - SB3 and torch fail in many ways on a bad file
        raise DataFormatError(f"{path}: unreadable SB3 model ({type(exc).__name__}: {exc})") from None
    if model.num_timesteps != state.num_timesteps:
        raise DataFormatError(f"{path}: the model is at {model.num_timesteps} steps, its resume state at "
                              f"{state.num_timesteps}")
    model.ep_info_buffer = info_buffer(state, model._stats_window_size)
    model.ep_success_buffer = deque(maxlen=model._stats_window_size)
    return model


def _pickled_fields(path: Path) -> set[str]:
    """The fields of an SB3 zip's ``data`` entry stored with cloudpickle (read as JSON, nothing unpickled)."""
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise DataFormatError(f"{path}: not an SB3 model zip ({type(exc).__name__}: {exc})") from None
    return {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v}
