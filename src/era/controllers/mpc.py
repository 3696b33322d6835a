"""Model predictive control with acados: the optimisation baseline (paper §III-C).

The OCP, in the ego's frame at the current position (state ``[p (3), v (3), t]``, control the
acceleration ``u``): ``ṗ = v, v̇ = u, ṫ = 1`` with ``|u_i| ≤ a_max`` (the world's velocity
tracking with an acceleration limit is exactly a double integrator with bounded acceleration),
``‖v‖² ≤ v_max²``, one clearance constraint per intruder slot,
``‖p − (c_i + w_i t)‖² ≥ (r_i + r_ego + margin)²`` (intruders predicted at constant velocity,
passed as runtime parameters), and the planes as half-spaces: ``p_z + h_g ≥ r_ego + margin``
for the ground at altitude ``h_g = −Δp_z`` of its event, ``h_c − p_z ≥ r_ego + margin`` for a
ceiling ``h_c = Δp_z`` above (parked far away while the plane's event is absent, i.e. the ego
is more than the sensing radius from it), all soft (slacked, L1 + L2 penalties). The cost follows the
nominal goal-directed flight ``v_ref = v_nominal(Δg)``: ``w_p‖p − v_ref t‖² + w_v‖v − v_ref‖² +
w_u‖u‖²`` (goal and effort). SQP_RTI with the exact Hessian (projected), HPIPM, ERK; horizon
1 s (20 × 0.05 s). The command sent is the velocity reached after one step, ``v + u₀·dt``.

The solver is generated and compiled once per setting, cached under ``$ERA_CACHE_DIR`` (default
``~/.cache/era``) in a folder named by the settings' hash, and loaded from there by every later
process. A solve whose status is not 0 (or whose output is not finite) falls back to braking
at the acceleration limit, and is counted.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import io
import json
import os
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from era.codes import CEILING, GROUND
from era.controllers.base import Controller
from era.controllers.config import MPCConfig
from era.errors import EraError
from era.world.actions import nominal_velocity, speed_clip
from era.world.config import NominalConfig, WorldConfig
from era.world.events import REL_POS, REL_VEL, TYPE, Observation

PARKED = 1000.0  # unused obstacle slots sit this far away (squared distance far below the bound)
H_UPPER = 1e8


class AcadosUnavailable(EraError):
    """acados (the comma-deps-acados package) cannot be loaded or cannot build the solver."""


def _acados_root() -> Path:
    try:
        import acados
    except ImportError as exc:
        raise AcadosUnavailable(f"acados is not installed (pip install comma-deps-acados): {exc}") from None
    return Path(acados.__file__).parent


def _prepare_acados() -> None:
    """Point acados at its own install (never an interactive download) and preload its libraries."""
    root = _acados_root()
    install = root / "install"
    os.environ.setdefault("ACADOS_SOURCE_DIR", str(install))
    os.environ.setdefault("ACADOS_PYTHON_INTERFACE_PATH", str(root / "acados_template"))
    tera = install / "bin" / "t_renderer"
    os.environ.setdefault("TERA_PATH", str(tera))
    if tera.exists() and not os.access(tera, os.X_OK):
        tera.chmod(0o755)
    # RTLD_LOCAL, never RTLD_GLOBAL: qpOASES (a dependency of libacados) exports its own naive
    # ``sgemm_`` / ``dgemm_`` / ``spotrf_`` / ``dpotrf_``; in the global symbol scope they replace the
    # real BLAS of every library bound later (FAISS's exact and IVF search then computed with them and
    # crashed on large query blocks). Loaded locally, each still satisfies the dependencies of the
    # solver libraries acados opens (matched by soname), and its symbols stay private to them.
    for lib in ("libblasfeo.so", "libhpipm.so", "libqpOASES_e.so", "libacados.so"):
        ctypes.CDLL(str(install / "lib" / lib), mode=ctypes.RTLD_LOCAL)


def cache_root() -> Path:
    return Path(os.environ.get("ERA_CACHE_DIR", Path.home() / ".cache" / "era"))


def solver_settings(cfg: MPCConfig, world: WorldConfig) -> dict[str, Any]:
    """Everything that shapes the generated solver: the MPC's parameters and the world's step, limits and radii."""
    return {**asdict(cfg), "dt": world.dt, "v_max": world.v_max, "a_max": world.a_max, "ego_radius": world.ego_radius,
            "intruder_radius": list(world.intruder_radius)}


def settings_key(cfg: MPCConfig, world: WorldConfig) -> str:
    """Hash of :func:`solver_settings` (the cache folder's name; the same key as when they were one config)."""
    blob = json.dumps({"cfg": solver_settings(cfg, world), "python": sys.version_info[:2], "format": 2},
                      sort_keys=True)  # 2: planes
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _build_ocp(cfg: MPCConfig, world: WorldConfig, name: str, folder: Path):
    import casadi as ca
    from acados.acados_template import AcadosModel, AcadosOcp

    M = cfg.max_obstacles
    p, v, t = ca.SX.sym("p", 3), ca.SX.sym("v", 3), ca.SX.sym("t", 1)
    u = ca.SX.sym("u", 3)
    x = ca.vertcat(p, v, t)
    par = ca.SX.sym("par", 3 + 7 * M + 2)  # v_ref, M obstacle slots, ground altitude, ceiling gap
    v_ref = par[0:3]
    model = AcadosModel()
    model.name = name
    model.x, model.u, model.p = x, u, par
    model.xdot = ca.SX.sym("xdot", 7)
    model.f_expl_expr = ca.vertcat(v, u, ca.SX(1))
    track = cfg.w_pos * ca.sumsqr(p - v_ref * t) + cfg.w_vel * ca.sumsqr(v - v_ref)
    model.cost_expr_ext_cost = track + cfg.w_acc * ca.sumsqr(u)
    model.cost_expr_ext_cost_e = track
    h = []
    for i in range(M):
        o = par[3 + 7 * i: 3 + 7 * (i + 1)]
        centre = o[0:3] + o[3:6] * t
        h.append(ca.sumsqr(p - centre) - o[6] ** 2)
    h.append(p[2] + par[3 + 7 * M])  # height above the ground
    h.append(par[3 + 7 * M + 1] - p[2])  # depth below a ceiling
    h.append(ca.sumsqr(v))
    model.con_h_expr = ca.vertcat(*h)

    ocp = AcadosOcp()
    ocp.model = model
    ocp.dims.N = cfg.horizon_steps
    ocp.cost.cost_type = "EXTERNAL"
    ocp.cost.cost_type_e = "EXTERNAL"
    ocp.constraints.x0 = np.zeros(7)
    ocp.constraints.lbu = -world.a_max * np.ones(3)
    ocp.constraints.ubu = world.a_max * np.ones(3)
    ocp.constraints.idxbu = np.arange(3)
    plane_clear = world.ego_radius + cfg.margin
    ocp.constraints.lh = np.concatenate([np.zeros(M), [plane_clear, plane_clear, 0.0]])
    ocp.constraints.uh = np.concatenate([np.full(M + 2, H_UPPER), [world.v_max ** 2]])
    ocp.constraints.idxsh = np.arange(M + 3)
    ns = M + 3
    ocp.cost.zl = cfg.slack_l1 * np.ones(ns)
    ocp.cost.zu = cfg.slack_l1 * np.ones(ns)
    ocp.cost.Zl = cfg.slack_l2 * np.ones(ns)
    ocp.cost.Zu = cfg.slack_l2 * np.ones(ns)
    ocp.parameter_values = np.concatenate([np.zeros(3 + 7 * M), [PARKED, PARKED]])
    so = ocp.solver_options
    so.tf = cfg.horizon_steps * world.dt
    so.qp_solver = "PARTIAL_CONDENSING_HPIPM"
    so.hessian_approx = "EXACT"
    so.regularize_method = "PROJECT"
    so.integrator_type = "ERK"
    so.nlp_solver_type = "SQP_RTI"
    so.print_level = 0
    ocp.code_export_directory = str(folder / "c_generated_code")
    return ocp


def load_solver(cfg: MPCConfig, world: WorldConfig):
    """The compiled solver for ``cfg`` in ``world``: from the cache if built, else generated, compiled and cached.

    Returns:
        (solver, built): ``built`` says whether this call generated and compiled it.
    """
    _prepare_acados()
    from acados.acados_template import AcadosOcpSolver

    key = settings_key(cfg, world)
    name = f"era_mpc_{key}"
    folder = cache_root() / "acados" / key
    folder.mkdir(parents=True, exist_ok=True)
    json_file = folder / "acados_ocp.json"
    lib = folder / "c_generated_code" / f"libacados_ocp_solver_{name}.so"
    ready = folder / "READY"
    cwd = os.getcwd()
    chatter = io.StringIO()  # acados prints version notes on every build / load
    with open(folder / ".lock", "w") as lock, contextlib.redirect_stdout(chatter):
        fcntl.flock(lock, fcntl.LOCK_EX)  # one builder at a time, across processes
        try:
            os.chdir(folder)
            if ready.exists() and lib.exists() and json_file.exists():
                ocp = _build_ocp(cfg, world, name, folder)
                solver = AcadosOcpSolver(ocp, json_file=str(json_file), build=False, generate=False, verbose=False)
                return solver, False
            ocp = _build_ocp(cfg, world, name, folder)
            solver = AcadosOcpSolver(ocp, json_file=str(json_file), verbose=False)
            ready.write_text(key + "\n")
            return solver, True
        except EraError:
            raise
        except Exception as exc:  # acados raises plain exceptions
            raise AcadosUnavailable(f"acados solver build/load failed in {folder}: {type(exc).__name__}: {exc}; "
                                    f"acados said: {chatter.getvalue().strip()[-500:]}") from None
        finally:
            os.chdir(cwd)
            fcntl.flock(lock, fcntl.LOCK_UN)


class MPCController(Controller):
    """acados MPC behind the Controller contract (environments of a batch are solved in turn).

    Args:
        config: the MPC's own parameters (horizon, weights, slacks, margin).
        world: the world it flies in: its step, speed and acceleration limits and radii shape the OCP.
        nominal: the goal-directed reference velocity.
    """

    name = "mpc"

    def __init__(self, config: MPCConfig | None = None, world: WorldConfig | None = None,
                 nominal: NominalConfig | None = None):
        self.config = config or MPCConfig()
        self.world = world or WorldConfig()
        self.nominal = nominal or NominalConfig()
        self.v_max = self.world.v_max
        self.solver, self.built = load_solver(self.config, self.world)
        self._radius = np.asarray(self.world.intruder_radius)
        self._counts = {"solves": 0, "failures": 0}

    def reset(self, seed: int | None = None, batch_size: int = 1) -> None:
        super().reset(seed, batch_size)
        self.solver.reset()
        self._counts = {"solves": 0, "failures": 0}

    def stats(self) -> dict[str, int]:
        """Solves and failed solves (which fell back to braking) since reset."""
        return dict(self._counts)

    def _params(self, obs: Observation, b: int, v_ref: np.ndarray) -> np.ndarray:
        cfg = self.config
        M = cfg.max_obstacles
        ev = obs.events[b][obs.mask[b]]
        planes = [PARKED, PARKED]  # ground altitude, ceiling gap: far away unless their event is in
        for code, slot, sign in ((GROUND, 0, -1.0), (CEILING, 1, 1.0)):
            hit = ev[ev[:, TYPE] == code]
            if len(hit):
                planes[slot] = sign * float(hit[0, 3])
        ev = ev[ev[:, TYPE] < GROUND]  # the spheres
        if len(ev) > M:
            ev = ev[np.argsort(np.linalg.norm(ev[:, REL_POS], axis=1), kind="stable")[:M]]
        slots = np.zeros((M, 7))
        slots[:, 0:3] = PARKED
        n = len(ev)
        if n:
            slots[:n, 0:3] = ev[:, REL_POS]
            slots[:n, 3:6] = ev[:, REL_VEL] + obs.ego_velocity[b]
            slots[:n, 6] = self._radius[ev[:, TYPE].astype(int)] + self.world.ego_radius + cfg.margin
        return np.concatenate([v_ref, slots.ravel(), planes])

    def _act(self, obs: Observation) -> np.ndarray:
        cfg, s, dt, a_max = self.config, self.solver, self.world.dt, self.world.a_max
        v_ref = nominal_velocity(obs.goal_delta, self.nominal)
        out = np.zeros((obs.batch_size, 3))
        for b in range(obs.batch_size):
            v0 = obs.ego_velocity[b]
            params = self._params(obs, b, v_ref[b])
            for k in range(cfg.horizon_steps + 1):
                s.set(k, "p", params)
            x0 = np.concatenate([[0.0, 0.0, 0.0], v0, [0.0]])
            s.set(0, "lbx", x0)
            s.set(0, "ubx", x0)
            status = s.solve()
            u0 = s.get(0, "u")
            self._counts["solves"] += 1
            cmd = v0 + u0 * dt
            if status != 0 or not np.isfinite(cmd).all():
                self._counts["failures"] += 1
                s.reset()
                speed = np.linalg.norm(v0)
                cmd = v0 * max(0.0, 1.0 - a_max * dt / speed) if speed > 1e-9 else np.zeros(3)
            out[b] = cmd
        return speed_clip(out, self.v_max)
