"""User-written encounters for ``era bench --scenario FILE``, validated field by field."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from era.codes import INTRUDER_TYPES, STATIC
from era.errors import InputError
from era.world.config import WorldConfig
from era.world.sim import BEHAVIOURS, FixedIntruders

_KEYS = {"start", "goal", "steps", "intruders", "spawner"}
_INTRUDER_KEYS = {"type", "position", "velocity", "amplitude", "frequency", "behaviour", "turn_at", "turn_rate_deg",
                  "turn_for", "accel", "speed"}
#: The fields each behaviour takes (with its defaults; None: required).
_BEHAVIOUR_KEYS: dict[str, dict[str, float | None]] = {
    "straight": {},
    "manoeuvre": {"turn_at": None, "turn_rate_deg": None, "turn_for": None, "accel": 0.0},
    "pursuit": {"turn_rate_deg": None, "speed": None},
}


@dataclass(frozen=True)
class Scenario:
    """A fixed encounter: start, goal, step limit, pinned intruders, optional curriculum on top."""

    name: str
    start: np.ndarray
    goal: np.ndarray
    steps: int | None
    intruders: FixedIntruders
    spawner: str | None


def _vec3(where: str, value: Any) -> np.ndarray:
    if not (isinstance(value, list) and len(value) == 3 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value
    )):
        raise InputError(f"{where}: expected [x, y, z] of three finite numbers, got {value!r}")
    return np.asarray(value, dtype=np.float64)


def _non_negative(where: str, value: Any) -> float:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value >= 0):
        raise InputError(f"{where}: expected a finite number >= 0, got {value!r}")
    return float(value)


def _check_altitude(where: str, z: float, lowest: float, highest: float, what: str) -> None:
    """Refuse a body below the ground (its lowest allowed centre altitude) or above a ceiling."""
    if z < lowest:
        raise InputError(f"{where}: z = {z:g} is below the ground ({what} must be at least {lowest:g} m up)")
    if z > highest:
        raise InputError(f"{where}: z = {z:g} is above the ceiling ({what} must be at most {highest:g} m up)")


def parse_scenario(data: Any, name: str = "scenario", world: WorldConfig | None = None) -> Scenario:
    """Validate a decoded scenario JSON object against the world it will run in (default: the
    default WorldConfig): with a ground, no body may start below it (the ego's centre at least
    ``ego_radius`` up, a drone's or bird's ``intruder_floor``, a static's its radius), nor above
    a ceiling."""
    wc = world or WorldConfig()
    low = -np.inf if not wc.ground else 0.0
    high = np.inf if wc.ceiling is None else float(wc.ceiling)
    if not isinstance(data, dict):
        raise InputError(f"{name}: expected a JSON object, got {type(data).__name__}")
    unknown = set(data) - _KEYS
    if unknown:
        raise InputError(f"{name}: unknown field(s) {sorted(unknown)}; allowed: {sorted(_KEYS)}")
    for key in ("start", "goal", "intruders"):
        if key not in data:
            raise InputError(f"{name}: missing field {key!r}")
    start, goal = _vec3("start", data["start"]), _vec3("goal", data["goal"])
    steps = data.get("steps")
    if steps is not None and not (isinstance(steps, int) and not isinstance(steps, bool) and steps > 0):
        raise InputError(f"steps: expected an integer > 0, got {steps!r}")
    spawner = data.get("spawner")
    if spawner is not None and spawner not in ("medium", "extreme"):
        raise InputError(f"spawner: expected 'medium' or 'extreme', got {spawner!r}")
    intruders = data["intruders"]
    if not isinstance(intruders, list):
        raise InputError(f"intruders: expected a list, got {type(intruders).__name__}")
    pos, vel, kind, amp, freq, moves = [], [], [], [], [], []
    for i, item in enumerate(intruders):
        where = f"intruders[{i}]"
        if not isinstance(item, dict):
            raise InputError(f"{where}: expected an object, got {item!r}")
        extra = set(item) - _INTRUDER_KEYS
        if extra:
            raise InputError(f"{where}: unknown field(s) {sorted(extra)}; allowed: {sorted(_INTRUDER_KEYS)}")
        t = item.get("type")
        if t not in INTRUDER_TYPES:
            raise InputError(f"{where}.type: expected one of {sorted(INTRUDER_TYPES)}, got {t!r}")
        if "position" not in item:
            raise InputError(f"{where}: missing field 'position'")
        pos.append(_vec3(f"{where}.position", item["position"]))
        keep = wc.intruder_radius[STATIC] if t == "static" else wc.intruder_floor
        _check_altitude(f"{where}.position", float(pos[-1][2]), low + keep, high - keep, f"a {t}'s centre")
        v = _vec3(f"{where}.velocity", item["velocity"]) if "velocity" in item else np.zeros(3)
        if t == "static" and np.any(v != 0):
            raise InputError(f"{where}.velocity: a static intruder must have zero velocity, got {item['velocity']!r}")
        if t != "bird" and ("amplitude" in item or "frequency" in item):
            raise InputError(f"{where}: only birds take 'amplitude' and 'frequency'")
        vel.append(v)
        kind.append(INTRUDER_TYPES[t])
        amp.append(_non_negative(f"{where}.amplitude", item.get("amplitude", 0.0)))
        freq.append(_non_negative(f"{where}.frequency", item.get("frequency", 0.0)))
        moves.append(_behaviour(where, item, t, v, wc))
    for where, p in (("start", start), ("goal", goal)):
        _check_altitude(where, float(p[2]), low + wc.ego_radius, high - wc.ego_radius, "the ego's centre")
    move = np.array(moves, dtype=np.float64).reshape(-1, 6)  # code, turn_at, rate, accel, turn_steps, speed
    fixed = FixedIntruders(
        position=np.array(pos).reshape(-1, 3), velocity=np.array(vel).reshape(-1, 3),
        kind=np.array(kind, dtype=np.int8), amplitude=np.array(amp), frequency=np.array(freq),
        **({} if not move[:, 0].any() else {
            "behaviour": move[:, 0].astype(np.int8), "turn_at": move[:, 1].astype(np.int64), "turn_rate": move[:, 2],
            "accel": move[:, 3], "turn_steps": move[:, 4].astype(np.int64), "speed": move[:, 5]}),
    )
    return Scenario(name, start, goal, steps, fixed, spawner)


def _behaviour(where: str, item: dict, kind: str, velocity: np.ndarray, wc: WorldConfig) -> list[float]:
    """An intruder's ``behaviour`` and its fields, validated: ``straight`` (the default), ``manoeuvre``
    (straight for ``turn_at`` s, then a turn of ``turn_rate_deg`` deg/s for ``turn_for`` s with its speed
    changing by ``accel`` m/s², then straight on) or ``pursuit`` (each step it turns toward the ego by at
    most ``turn_rate_deg`` deg/s, at ``speed`` m/s, at most the ego's v_max). The row FixedIntruders holds."""
    name = item.get("behaviour", "straight")
    if name not in _BEHAVIOUR_KEYS:
        raise InputError(f"{where}.behaviour: expected one of {', '.join(_BEHAVIOUR_KEYS)}, got {name!r}")
    allowed = _BEHAVIOUR_KEYS[name]
    extra = {k for k in ("turn_at", "turn_rate_deg", "turn_for", "accel", "speed") if k in item} - set(allowed)
    if extra:
        raise InputError(f"{where}: behaviour {name!r} takes no {sorted(extra)}")
    if name == "straight":
        return [0.0] * 6
    if kind == "static":
        raise InputError(f"{where}.behaviour: a static intruder cannot {name}")
    if not np.any(velocity != 0):
        raise InputError(f"{where}.velocity: a {name} intruder needs a non-zero velocity (its heading now)")
    values = {}
    for key, default in allowed.items():
        if key not in item and default is None:
            raise InputError(f"{where}: behaviour {name!r} needs {key!r}")
        v = item.get(key, default)
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
            raise InputError(f"{where}.{key}: expected a finite number, got {v!r}")
        values[key] = float(v)
    dt = wc.dt
    if name == "manoeuvre":
        for key in ("turn_at", "turn_for"):
            if values[key] < 0:
                raise InputError(f"{where}.{key}: expected a time >= 0 (s), got {values[key]!r}")
        return [BEHAVIOURS.index(name), max(round(values["turn_at"] / dt), 1), math.radians(values["turn_rate_deg"]),
                values["accel"], max(round(values["turn_for"] / dt), 1), 0.0]
    if not values["turn_rate_deg"] > 0:
        raise InputError(f"{where}.turn_rate_deg: expected a turn rate > 0 (deg/s), got {values['turn_rate_deg']!r}")
    if not 0 < values["speed"] <= wc.v_max:
        raise InputError(f"{where}.speed: expected a speed in (0, v_max = {wc.v_max:g}] m/s, got {values['speed']!r}")
    return [BEHAVIOURS.index(name), 0.0, math.radians(values["turn_rate_deg"]), 0.0, 0.0, values["speed"]]


def load_scenario(path: str | os.PathLike, world: WorldConfig | None = None) -> Scenario:
    """Read and validate a scenario JSON file (against ``world``, see :func:`parse_scenario`)."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"{p}: no such scenario file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: not valid JSON ({exc})") from None
    return parse_scenario(data, p.stem, world)

