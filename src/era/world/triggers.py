"""Event triggers: which intruders enter the event list. The paper's distance trigger, and
a semantic one that sees a collision course before it is close; :func:`triggers_from_config` picks them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from era.world.config import EventConfig


@dataclass(frozen=True)
class TriggerContext:
    """What a trigger may look at, per environment and intruder slot."""

    rel_pos: np.ndarray  # [B,M,3] intruder minus ego position
    rel_vel: np.ndarray  # [B,M,3] intruder minus ego velocity
    distance: np.ndarray  # [B,M] centre distance
    intr_type: np.ndarray  # [B,M]
    active: np.ndarray  # [B,M]


Trigger = Callable[[TriggerContext], np.ndarray]
"""A trigger maps a context to a [B,M] bool mask of intruders that enter the event list."""


def distance_trigger(radius: float) -> Trigger:
    """The paper's trigger: an intruder closer than ``radius`` (centre distance, m)."""

    def fire(ctx: TriggerContext) -> np.ndarray:
        return ctx.active & (ctx.distance < radius)

    return fire


def closing_trigger(horizon: float, miss: float, max_range: float) -> Trigger:
    """A semantic trigger: an intruder on a collision course, seen before it is close.

    Fires when the predicted closest approach (constant velocities) comes within ``horizon``
    seconds, at a centre miss distance below ``miss`` m, for intruders within ``max_range`` m.
    """

    def fire(ctx: TriggerContext) -> np.ndarray:
        w2 = np.einsum("bmk,bmk->bm", ctx.rel_vel, ctx.rel_vel)
        t_star = -np.einsum("bmk,bmk->bm", ctx.rel_pos, ctx.rel_vel) / np.maximum(w2, 1e-9)
        closest = ctx.rel_pos + ctx.rel_vel * t_star[..., None]
        miss_d = np.sqrt(np.einsum("bmk,bmk->bm", closest, closest))
        return ctx.active & (ctx.distance < max_range) & (t_star > 0) & (t_star < horizon) & (miss_d < miss)

    return fire


def triggers_from_config(config: EventConfig) -> tuple[Trigger, ...]:
    """The distance trigger, plus the configured semantic trigger if any."""
    triggers: list[Trigger] = [distance_trigger(config.sensing_radius)]
    if config.semantic_trigger == "closing":
        triggers.append(closing_trigger(config.closing_horizon, config.closing_miss, config.closing_range))
    return tuple(triggers)
