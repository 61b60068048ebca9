"""Shared fixtures for the engine tests (Taichi CPU backend, float64).

Taichi compiles the kernels for every ``Simulation`` instance, so the tests
share a handful of session-scoped simulations (one per distinct config) and
reset them with ``set_state`` at the start of every test.
"""
from __future__ import annotations

import copy
import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))

import reference as ref  # noqa: E402

#: Box used by most tests: small enough that many pairs interact, larger than 2 r_a.
BOX = (10.0, 10.0, 12.0)


def make_cfg(N: int, N_u, lam, zeta, *, R: int | None = None, dt: float = 0.005,
             L=BOX, seed: int = 1, threads: int | None = None) -> dict:
    """A config dict for ``ts.load_config`` (per-replica lists allowed)."""
    if R is None:
        R = max(len(x) if isinstance(x, (list, tuple)) else 1 for x in (N_u, lam, zeta))
    backend = {"arch": "cpu", "precision": "f64"}
    if threads is not None:
        backend["threads"] = threads
    return {
        "model": {"N": N, "N_u": N_u, "lambda": lam, "zeta": zeta},
        "box": {"L": [float(x) for x in L]},
        "integrator": {"dt": dt, "steps": 10},
        "initial": {"kind": "random"},
        "ensemble": {"replicas": R, "seed": seed},
        "backend": backend,
    }


def params_for(cfg: dict) -> list[ref.Params]:
    """Reference parameters of every replica of ``cfg`` (paper defaults elsewhere)."""
    m = cfg["model"]
    R = cfg["ensemble"]["replicas"]

    def per(x):
        return list(x) if isinstance(x, (list, tuple)) else [x] * R

    return [ref.Params(N_u=int(nu), lam=float(la), zeta=float(ze), L=tuple(cfg["box"]["L"]))
            for nu, la, ze in zip(per(m["N_u"]), per(m["lambda"]), per(m["zeta"]))]


class SimHandle:
    """A Simulation together with its config dict and reference parameters."""

    def __init__(self, cfg_dict: dict):
        import taichi_school as ts
        self.cfg_dict = copy.deepcopy(cfg_dict)
        self.cfg = ts.load_config(copy.deepcopy(cfg_dict))
        self.sim = ts.Simulation(self.cfg)
        self.generation = self.sim._taichi_generation
        self.params = params_for(cfg_dict)
        self.R = cfg_dict["ensemble"]["replicas"]
        self.N = cfg_dict["model"]["N"]
        self.dt = cfg_dict["integrator"]["dt"]
        self.L = np.asarray(cfg_dict["box"]["L"], dtype=np.float64)
        self.K = max(p.N_u for p in self.params)


_CACHE: dict[str, SimHandle] = {}


def get_sim(cfg_dict: dict) -> SimHandle:
    """One shared SimHandle per distinct config (compiled once per session), made again
    when a test with other backend settings initialised Taichi again since (which frees
    every field, and a stale Simulation refuses to run)."""
    from taichi_school.engine import backend
    key = json.dumps(cfg_dict, sort_keys=True)
    if key not in _CACHE or _CACHE[key].generation != backend.generation():
        _CACHE[key] = SimHandle(cfg_dict)
    return _CACHE[key]


# --- tiny run configs (run folder, CLI and online-analysis tests) -------------

#: The school every run test builds on: 40 agents in a sphere of radius 2 in a 10^3 box.
TINY_RUN = {
    "model": {"N": 40},
    "box": {"L": [10, 10, 10]},
    "integrator": {"dt": 0.005, "t_end": 1},
    "initial": {"kind": "sphere", "radius": 2.0},
    "backend": {"arch": "cpu", "precision": "f64"},
    "output": {"observe_every": 0.05, "trajectory_every": 0.25},
}


def tiny_config(name: str = "tiny", *, N: int = 40, t_end: float = 1, replicas: int | None = None,
                seed: int | None = None, **sections) -> dict:
    """A fresh copy of :data:`TINY_RUN` named ``name`` with ``model.N`` and
    ``integrator.t_end``; ``replicas``/``seed`` set ``ensemble`` (absent when
    both are None). Each keyword section (``output={...}``, ``analysis={...}``)
    updates that section key by key (a new section is added); ``None`` drops it
    (``backend=None`` leaves the backend to the config defaults)."""
    cfg = copy.deepcopy(TINY_RUN)
    cfg["name"] = name
    cfg["model"]["N"] = N
    cfg["integrator"]["t_end"] = t_end
    if replicas is not None or seed is not None:
        cfg["ensemble"] = {k: v for k, v in (("replicas", replicas), ("seed", seed)) if v is not None}
    for section, value in sections.items():
        if value is None:
            cfg.pop(section, None)
        elif isinstance(value, dict) and isinstance(cfg.get(section), dict):
            cfg[section].update(copy.deepcopy(value))
        else:
            cfg[section] = copy.deepcopy(value)
    return cfg


# --- the configs used across the suite ---------------------------------------

#: 64 agents, two replicas with different control parameters.
CFG_A = make_cfg(64, [3, 2], [9.0, 5.0], [0.5, 1.5])
#: 200 agents (dense states), two replicas.
CFG_B = make_cfg(200, [3, 1], [9.0, 0.5], [0.0, 2.0])
#: 4 agents for the physics checks; dt = 0.01 and its double.
CFG_P = make_cfg(4, [3, 1], [9.0, 5.0], [0.0, 1.0], dt=0.01)
CFG_P2 = make_cfg(4, [3, 1], [9.0, 5.0], [0.0, 1.0], dt=0.02)


# Function-scoped: get_sim keeps one per config, and makes it again if Taichi was
# initialised again since.
@pytest.fixture
def sim_a() -> SimHandle:
    return get_sim(CFG_A)


@pytest.fixture
def sim_b() -> SimHandle:
    return get_sim(CFG_B)


@pytest.fixture
def sim_p() -> SimHandle:
    return get_sim(CFG_P)


@pytest.fixture
def sim_p2() -> SimHandle:
    return get_sim(CFG_P2)


# --- state generators -----------------------------------------------------------

def random_positions(rng, N, L=BOX, blob: float = 0.5):
    """Half (``blob``) of the agents in a dense Gaussian blob, the rest uniform in
    the box; a few pushed outside the box to exercise wrapping."""
    L = np.asarray(L, dtype=np.float64)
    nb = int(round(blob * N))
    centre = rng.uniform(0, 1, 3) * L
    pos = np.concatenate([centre + 0.9 * rng.normal(size=(nb, 3)),
                          rng.uniform(0, 1, (N - nb, 3)) * L])
    pos = pos[rng.permutation(N)]
    out = rng.choice(N, size=max(1, N // 8), replace=False)
    pos[out] += rng.integers(-2, 3, size=(len(out), 3)) * L
    return pos


def random_velocities(rng, N):
    v = rng.normal(size=(N, 3))
    v *= rng.uniform(0.3, 1.6, (N, 1)) / np.linalg.norm(v, axis=1, keepdims=True)
    return v


def mixed_timers(rng, R, N, params, dt):
    """Lambda_i in {0, lambda} and matching timers: a running period has
    timer = k dt (k = 1..20), an off agent has timer 0."""
    lam = np.zeros((R, N))
    timer = np.zeros((R, N))
    for r, p in enumerate(params):
        on = rng.random(N) < 0.5
        lam[r, on] = p.lam
        timer[r, on] = rng.integers(1, int(round(p.tau / dt)) + 1, on.sum()) * dt
    return lam, timer


def random_state(rng, h: SimHandle, blob: float = 0.5):
    """(positions, velocities, attraction, timer), each (R, N, ...)."""
    pos = np.stack([random_positions(rng, h.N, h.L, blob) for _ in range(h.R)])
    vel = np.stack([random_velocities(rng, h.N) for _ in range(h.R)])
    lam, timer = mixed_timers(rng, h.R, h.N, h.params, h.dt)
    return pos, vel, lam, timer


def sigterm_at_step(monkeypatch, step_count: int):
    """Make ``Simulation.step`` send this process one SIGTERM once the step count reaches
    ``step_count``, as a user or a batch system would in the middle of a run. Returns
    the original ``Simulation.step`` (to put back before a resume)."""
    import signal

    from taichi_school.engine.simulation import Simulation
    original = Simulation.step
    sent = []

    def step(self, n=1, **options):
        original(self, n, **options)
        if self.step_count >= step_count and not sent:
            sent.append(1)
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(Simulation, "step", step)
    return original


def command(*args) -> list[str]:
    """The ``taichi-school`` command line as a subprocess of this Python."""
    return [sys.executable, "-m", "taichi_school", *args]


def subprocess_env() -> dict:
    """The environment for a ``taichi-school`` subprocess: the installed package, not a
    checkout on PYTHONPATH shadowing it."""
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    return env


def require_part(problem: str | None) -> None:
    """Skip with ``problem`` (why a real part a test needs, SLURM or a Vulkan device, is not
    usable here), or fail under ``CI=true``, where CI has installed the part and a missing
    one is a broken CI, not a reason to skip. ``None``: the part is there."""
    if problem:
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true but {problem}")
        pytest.skip(problem)
