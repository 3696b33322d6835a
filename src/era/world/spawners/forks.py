"""The dilemma family (benchmark blocks ``fork`` and ``fork-dense``): encounters with two or more
equally good avoidance directions whose average is a collision.

Each encounter is built around the ego's nominal path at the moment it is spawned: the straight
line from the ego toward the goal, flown at ``ForkConfig.nominal_speed``. Every encounter is
mirror-symmetric about that line (and the vertical plane through it), so the left and the right
escape are equally good and a controller that averages them flies straight into it:

* ``wall``: a row of statics across the path at the ego's altitude, a centre block on the path
  and, on either side of it, an opening of the same width, then more wall;
* ``head-on``: one drone flying straight down the path at the ego;
* ``head-on-pair``: two drones side by side, too close together to pass between, flying down the
  path at the ego (escape: around either side);
* ``crossing-pair``: two drones from mirrored bearings on the left and the right, both reaching
  the ego's predicted position at the same time (their pushes cancel; escape: ahead or behind).

Distances, opening widths, spacings, times to collision and speeds are drawn per encounter
(seeded). A new encounter comes once the previous one is passed (every member behind the ego or
older than ``max_age``), ``gap`` seconds later, while the goal is farther than the encounter.

Fork intruders are pinned slots (see :meth:`~era.world.sim.World.spawn`), so a background
curriculum (``fork-dense``) neither counts nor recycles them; this spawner despawns and unpins
its own slots. Bodies stay above the ground: an encounter whose members would sit below the
world's altitude band is lifted into it as a whole (the symmetry is kept).
"""

from __future__ import annotations

import numpy as np

from era.codes import DRONE, STATIC
from era.world.geometry import norm, unit
from era.world.sim import World
from era.world.spawners.common import CompositeSpawner, Family, check_capacity, fill_slots, heading_basis, rotate
from era.world.spawners.config import CurriculumConfig, ForkConfig
from era.world.spawners.curriculum import CurriculumSpawner

#: The family's benchmark blocks.
FORK_BLOCKS = ("fork", "fork-dense")
WALL, HEAD_ON, HEAD_ON_PAIR, CROSSING_PAIR = range(4)
FORK_KINDS = ("wall", "head-on", "head-on-pair", "crossing-pair")
#: ``intr_mode`` codes of fork intruders (after the curriculum's four encounter modes).
FORK_MODE_BASE = 4


class ForkSpawner:
    """One symmetric dilemma encounter at a time ahead of the ego (see the module docstring)."""

    def __init__(self, config: ForkConfig | None = None):
        self.config = config or ForkConfig()
        self._mine: np.ndarray | None = None  # [B,M] bool: slots holding this spawner's intruders
        self._free_at: np.ndarray | None = None  # [B] time from which a new encounter may come (s)

    @property
    def size(self) -> int:
        """Most intruders one encounter uses (a wall)."""
        return 2 * self.config.wall_centre + 1 + 2 * self.config.wall_outer

    def reset(self, world: World, rng: np.random.Generator) -> None:
        check_capacity(world.config, self.size, "wall_outer")
        B, M = world.batch_size, world.config.max_intruders
        self._mine = np.zeros((B, M), dtype=bool)
        self._free_at = np.full(B, self.config.first_delay)
        self.update(world, rng)

    def update(self, world: World, rng: np.random.Generator) -> None:
        cfg, s = self.config, world.state
        if self._mine is None or self._mine.shape != s.active.shape:
            self._mine = np.zeros(s.active.shape, dtype=bool)
            self._free_at = np.full(world.batch_size, cfg.first_delay)
        mine = self._mine & s.active
        # passed: behind the ego along the goal direction, or too old
        g = unit(s.goal - s.ego_pos)
        along = np.einsum("bmk,bk->bm", s.intr_pos - s.ego_pos[:, None, :], g)
        done = mine & ((along < -cfg.pass_margin) | (s.intr_age > cfg.max_age))
        if done.any():
            world.despawn(done)
            s.pinned[done] = False
            self._mine[done] = False
            ended = done.any(axis=1) & ~(self._mine & s.active).any(axis=1)
            self._free_at[ended] = s.time[ended] + cfg.gap
        busy = (self._mine & s.active).any(axis=1)
        goal_dist = norm(s.goal - s.ego_pos)
        due = ~busy & ~s.reached & (s.time >= self._free_at - 1e-9) & (goal_dist > cfg.min_goal_distance)
        free = (~s.active & ~s.pinned).sum(axis=1)
        due &= free >= self.size
        envs = np.nonzero(due)[0]
        if len(envs):
            self._spawn(world, rng, envs)

    def _spawn(self, world: World, rng: np.random.Generator, envs: np.ndarray) -> None:
        cfg, s, wc = self.config, world.state, world.config
        n = len(envs)
        kind_e = rng.choice(4, size=n, p=cfg.kind_probs)
        T = rng.uniform(*cfg.ttc, n)
        speed = rng.uniform(*cfg.speed, n)
        opening = rng.uniform(*cfg.opening, n)
        spacing = rng.uniform(*cfg.pair_spacing, n)
        cross_yaw = np.deg2rad(rng.uniform(*cfg.crossing_yaw_deg, n))
        ego_p = s.ego_pos[envs]
        f, left, up = heading_basis(s.goal[envs] - ego_p)
        meet = ego_p + f * (cfg.nominal_speed * T)[:, None]  # where the ego on its nominal path is at T

        # every encounter as up to K members: offset from the meeting point (along left), velocity
        K = self.size
        r_static = wc.intruder_radius[STATIC]
        lateral = np.zeros((n, K))
        member = np.zeros((n, K), dtype=bool)
        vel = np.zeros((n, K, 3))
        body = np.full((n, K), DRONE, dtype=np.int8)
        # wall: centre block of 2·wall_centre + 1 statics on the path, then the openings, then wall
        step = 2.0 * r_static + cfg.wall_spacing
        c = cfg.wall_centre
        j = np.arange(K)
        centre_off = (j - c) * step  # members 0..2c: the centre block
        outer = j - (2 * c + 1)  # members beyond: outer wall, alternating sides
        side = np.where(outer % 2 == 0, 1.0, -1.0)
        k_out = outer // 2  # 0, 0, 1, 1, ...
        edge = c * step + r_static  # half-width of the centre block
        outer_off = side[None, :] * (edge + opening[:, None] + r_static + k_out[None, :] * step)
        wall_off = np.where((j <= 2 * c)[None, :], centre_off[None, :], outer_off)
        w = kind_e == WALL
        lateral[w] = wall_off[w]
        member[w] = True
        body[w] = STATIC
        # head-on: one drone down the path
        h1 = kind_e == HEAD_ON
        member[h1, 0] = True
        vel[h1, 0] = -f[h1] * speed[h1, None]
        # head-on pair: two drones ±spacing/2 across the path
        h2 = kind_e == HEAD_ON_PAIR
        member[h2, :2] = True
        lateral[h2, 0], lateral[h2, 1] = spacing[h2] / 2, -spacing[h2] / 2
        vel[h2, 0] = vel[h2, 1] = -f[h2] * speed[h2, None]
        # crossing pair: from mirrored bearings ±yaw, both at the meeting point at T
        cp = kind_e == CROSSING_PAIR
        member[cp, :2] = True
        zero = np.zeros(int(cp.sum()))
        for k, sgn in ((0, 1.0), (1, -1.0)):
            vel[cp, k] = -rotate(f[cp], left[cp], up[cp], sgn * cross_yaw[cp], zero) * speed[cp, None]

        pos = meet[:, None, :] + lateral[..., None] * left[:, None, :] - vel * T[:, None, None]
        # statics stand still at the meeting row; keep every member in the altitude band, lifting the
        # whole encounter (its symmetry kept) when one would sit below the floor
        lo, hi = world.altitude_band(body)
        low = np.where(member, lo - np.minimum(pos[..., 2], meet[:, None, 2]), -np.inf).max(axis=1)
        lift = np.maximum(low, 0.0)
        high = np.where(member, np.maximum(pos[..., 2], meet[:, None, 2]) - hi, -np.inf).max(axis=1)
        lift = np.where(high > 0, -high, lift)
        pos[..., 2] += lift[:, None]

        b_loc, k_loc = np.nonzero(member)  # by environment, then member: the order of the picked slots
        # the slots: this environment's first free, unpinned ones, sorted by environment then slot,
        # as (b_loc, k_loc) by environment then member
        need = np.zeros(world.batch_size, dtype=np.int64)
        need[envs] = member.sum(axis=1)
        pb, pm, _ = fill_slots(world, need)
        mode = (FORK_MODE_BASE + kind_e[b_loc]).astype(np.int8)
        world.spawn(pb, pm, pos[b_loc, k_loc], vel[b_loc, k_loc], body[b_loc, k_loc], mode=mode,
                    ttc=T[b_loc], pinned=True)
        self._mine[pb, pm] = True


def fork_block_spawner(name: str, difficulty: float | None = None, config: ForkConfig | None = None):
    """The spawner of a fork block: ``fork`` (dilemmas alone) or ``fork-dense`` (dilemmas over the
    curriculum profile ``ForkConfig.background``). The encounters have no difficulty knob: ``difficulty``
    is ignored."""
    cfg = config or ForkConfig()
    if name == "fork":
        return ForkSpawner(cfg)
    if name == "fork-dense":
        return CompositeSpawner(ForkSpawner(cfg), CurriculumSpawner(CurriculumConfig(profile=cfg.background)))
    raise ValueError(name)


FAMILY = Family(FORK_BLOCKS, fork_block_spawner)
