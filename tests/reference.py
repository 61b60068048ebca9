"""Brute-force NumPy (float64) reference of the fish-school model.

Written from ``docs/model.md`` alone, independently of the Taichi engine, so the
test-suite can check the engine against it. The model is Eq. (1) of

* S. Ito and N. Uchida, "Emergence of a giant rotating cluster of fish in
  three dimensions by local interactions", J. Phys. Soc. Jpn. 91, 064806
  (2022), arXiv:2106.05892, and
* S. Ito and N. Uchida, "Effect of gravitational field on collective motion
  of fish", EPL,

    tau0 dv_i/dt = (v0 - |v_i|) v_i/|v_i|                                  self-propulsion
                 + 1/|L_i| sum_{j in L_i} g(|r_ij|) (v_j - v_i)             alignment
                 + 1/|L_i| sum_{j in L_i} g(|r_ij|) (v_r r_ij/|r_ij| - v_i)  repulsion
                 + Lambda_i/|A_i| sum_{j in A_i} (v_a r_ji/|r_ji| - v_i)     attraction
                 - zeta v_{z,i} e_z                                         gravity

with g(r) = r_b/r for r <= r_b and 1 otherwise, r_ij = r_i - r_j taken as
the minimum image in the periodic box.

Conventions fixed here (and expected of the engine):

* L_i: the up-to-N_u nearest j != i with |r_ij| <= r_e, ordered by
  (distance, index), so ties go to the smaller index.
* A_i: every j != i with r_e < |r_ij| <= r_a (no cap).
* Empty L_i or A_i contribute exactly 0 (no division by zero).
* Zero velocity: v/|v| is taken as 0 in the self-propulsion term.
* Coincident agents (|r_ij| = 0 exactly): the direction r_ij/|r_ij| is taken
  as 0 and g = 1 for that pair (the pair still belongs to L_i, since
  0 <= r_e).
* Timer rule (docs/model.md §2.2): at the start of every step, from the
  state at the start of the step, compute |L_i|. If no attraction period is
  running (timer_i < dt/2): |L_i| < N_u switches on / renews
  (Lambda_i = lambda, timer_i = tau), otherwise Lambda_i = 0 and timer_i = 0.
  Lambda is then held fixed over one classical RK4 step (L_i, A_i recomputed
  at every stage), after which timer_i -= dt for every agent with timer_i > 0.

Everything works on one replica at a time: positions and velocities are
(N, 3) float64 arrays. Positions may be anywhere (unwrapped); only minimum
image differences are used.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

__all__ = [
    "Params", "wrap", "pair_vectors", "neighbour_lists", "shell_mask", "shell_sizes",
    "excluded_volume", "acceleration_terms", "acceleration", "timer_update",
    "rk4_step", "step", "integrate", "TERMS",
]

#: Names of the five terms of Eq. (1), in the order of the equation.
TERMS = ("self_propulsion", "alignment", "repulsion", "attraction", "gravity")


@dataclass(frozen=True)
class Params:
    """Parameters of one replica. Defaults are the paper's fixed values (docs/model.md §3)."""

    N_u: int = 3
    lam: float = 9.0
    zeta: float = 0.0
    L: tuple = (40.0, 40.0, 50.0)
    r_e: float = 1.0
    r_b: float = 2.0 / 3.0
    r_a: float = 5.0
    v0: float = 1.0
    v_r: float = 1.0
    v_a: float = 5.0
    tau: float = 0.1
    tau0: float = 1.0

    def with_(self, **kw) -> "Params":
        return replace(self, **kw)


def wrap(pos: np.ndarray, L) -> np.ndarray:
    """Positions folded into [0, L) (x - L floor(x/L))."""
    pos = np.asarray(pos, dtype=np.float64)
    L = np.asarray(L, dtype=np.float64)
    w = pos - L * np.floor(pos / L)
    return np.where(w >= L, w - L, w)


def pair_vectors(pos: np.ndarray, L) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-image r_ij = r_i - r_j, shape (N, N, 3), and |r_ij|, shape (N, N).

    Positions are first folded into the box, so two images of the same point
    (exactly representable) give bitwise identical pair vectors; this keeps
    exact ties exact across the periodic boundary.
    """
    L = np.asarray(L, dtype=np.float64)
    pos = wrap(pos, L)
    rij = pos[:, None, :] - pos[None, :, :]
    rij = rij - L * np.round(rij / L)
    d = np.sqrt(np.einsum("ijk,ijk->ij", rij, rij))
    return rij, d


def _candidates(d: np.ndarray, r_e: float) -> np.ndarray:
    n = d.shape[0]
    return (d <= r_e) & ~np.eye(n, dtype=bool)


def neighbour_lists(pos: np.ndarray, p: Params, K: int | None = None,
                    d: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """L_i for every i: (idx (N, K) padded with -1, count (N,)).

    ``K`` (>= p.N_u) is the padded width (default N_u). Sorted by (distance, index).
    """
    if d is None:
        _, d = pair_vectors(pos, p.L)
    n = d.shape[0]
    K = p.N_u if K is None else K
    assert K >= p.N_u
    cand = _candidates(d, p.r_e)
    key = np.where(cand, d, np.inf)
    jj = np.broadcast_to(np.arange(n), (n, n))
    order = np.lexsort((jj, key), axis=-1)[:, : p.N_u]      # primary key: distance
    valid = np.take_along_axis(cand, order, axis=1)
    idx = np.full((n, K), -1, dtype=np.int64)
    m = order.shape[1]
    idx[:, :m] = np.where(valid, order, -1)
    return idx, valid.sum(axis=1).astype(np.int64)


def neighbour_mask(idx: np.ndarray, n: int) -> np.ndarray:
    """(N, N) boolean membership matrix M[i, j] = (j in L_i)."""
    m = np.zeros((idx.shape[0], n), dtype=bool)
    rows, cols = np.nonzero(idx >= 0)
    m[rows, idx[rows, cols]] = True
    return m


def shell_mask(d: np.ndarray, p: Params) -> np.ndarray:
    """(N, N) boolean A[i, j] = (j in A_i): r_e < |r_ij| <= r_a, j != i."""
    n = d.shape[0]
    return (d > p.r_e) & (d <= p.r_a) & ~np.eye(n, dtype=bool)


def shell_sizes(pos: np.ndarray, p: Params) -> np.ndarray:
    """|A_i| for every i, shape (N,)."""
    _, d = pair_vectors(pos, p.L)
    return shell_mask(d, p).sum(axis=1).astype(np.int64)


def excluded_volume(d: np.ndarray, r_b: float) -> np.ndarray:
    """g(r) = r_b/r for r <= r_b, 1 for r > r_b; g(0) = 1 (coincident agents)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(d > r_b, 1.0, r_b / d)
    return np.where(d == 0.0, 1.0, g)


def acceleration_terms(pos: np.ndarray, vel: np.ndarray, lam_i: np.ndarray,
                       p: Params) -> dict[str, np.ndarray]:
    """The five terms of Eq. (1), each (N, 3) and already divided by tau0.

    ``lam_i`` is Lambda_i, shape (N,) (or a scalar), held as given.
    """
    pos = np.asarray(pos, dtype=np.float64)
    vel = np.asarray(vel, dtype=np.float64)
    n = pos.shape[0]
    lam_i = np.broadcast_to(np.asarray(lam_i, dtype=np.float64), (n,))
    rij, d = pair_vectors(pos, p.L)

    # unit vectors e_ij = r_ij/|r_ij| (0 for coincident agents)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.where(d[..., None] > 0.0, rij / d[..., None], 0.0)

    # self-propulsion
    speed = np.linalg.norm(vel, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        heading = np.where(speed[:, None] > 0.0, vel / speed[:, None], 0.0)
    sp = (p.v0 - speed)[:, None] * heading

    # alignment and repulsion over L_i
    idx, cnt = neighbour_lists(pos, p, d=d)
    Lm = neighbour_mask(idx, n).astype(np.float64)
    w = Lm * excluded_volume(d, p.r_b)                       # (N, N) weights g_ij
    inv_cnt = np.where(cnt > 0, 1.0 / np.maximum(cnt, 1), 0.0)
    dv = vel[None, :, :] - vel[:, None, :]                   # v_j - v_i
    align = inv_cnt[:, None] * np.einsum("ij,ijk->ik", w, dv)
    rep_vec = p.v_r * e - vel[:, None, :]                    # v_r e_ij - v_i
    rep = inv_cnt[:, None] * np.einsum("ij,ijk->ik", w, rep_vec)

    # attraction over A_i: v_a r_ji/|r_ji| - v_i = -v_a e_ij - v_i
    Am = shell_mask(d, p).astype(np.float64)
    na = Am.sum(axis=1)
    coef = np.where(na > 0, lam_i / np.maximum(na, 1.0), 0.0)
    att_vec = -p.v_a * e - vel[:, None, :]
    att = coef[:, None] * np.einsum("ij,ijk->ik", Am, att_vec)

    # gravity
    grav = np.zeros_like(vel)
    grav[:, 2] = -p.zeta * vel[:, 2]

    inv_tau0 = 1.0 / p.tau0
    return {
        "self_propulsion": sp * inv_tau0,
        "alignment": align * inv_tau0,
        "repulsion": rep * inv_tau0,
        "attraction": att * inv_tau0,
        "gravity": grav * inv_tau0,
    }


def acceleration(pos, vel, lam_i, p: Params) -> np.ndarray:
    """dv/dt of Eq. (1), (N, 3)."""
    t = acceleration_terms(pos, vel, lam_i, p)
    return t["self_propulsion"] + t["alignment"] + t["repulsion"] + t["attraction"] + t["gravity"]


def timer_update(pos, lam_i, timer, p: Params, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Start-of-step timer rule: returns (Lambda_i, timer_i) to use for this step."""
    _, cnt = neighbour_lists(pos, p)
    lam_i = np.asarray(lam_i, dtype=np.float64).copy()
    timer = np.asarray(timer, dtype=np.float64).copy()
    off = timer < 0.5 * dt
    want = cnt < p.N_u
    lam_i[off] = np.where(want[off], p.lam, 0.0)
    timer[off] = np.where(want[off], p.tau, 0.0)
    return lam_i, timer


def rk4_step(pos, vel, lam_i, p: Params, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One classical RK4 step of dr/dt = v, dv/dt = a(r, v) with Lambda_i fixed."""
    pos = np.asarray(pos, dtype=np.float64)
    vel = np.asarray(vel, dtype=np.float64)
    k1r, k1v = vel, acceleration(pos, vel, lam_i, p)
    k2r = vel + 0.5 * dt * k1v
    k2v = acceleration(pos + 0.5 * dt * k1r, k2r, lam_i, p)
    k3r = vel + 0.5 * dt * k2v
    k3v = acceleration(pos + 0.5 * dt * k2r, k3r, lam_i, p)
    k4r = vel + dt * k3v
    k4v = acceleration(pos + dt * k3r, k4r, lam_i, p)
    pos_new = pos + dt / 6.0 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
    vel_new = vel + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return pos_new, vel_new


def step(pos, vel, lam_i, timer, p: Params, dt: float):
    """One full step: timer rule, RK4, timer countdown. Returns (pos, vel, lam_i, timer)."""
    lam_i, timer = timer_update(pos, lam_i, timer, p, dt)
    pos, vel = rk4_step(pos, vel, lam_i, p, dt)
    timer = np.where(timer > 0.0, timer - dt, timer)
    return pos, vel, lam_i, timer


def integrate(pos, vel, lam_i, timer, p: Params, dt: float, n: int, record: bool = False):
    """``n`` steps of :func:`step`. Returns the final (pos, vel, lam_i, timer)
    or, with ``record``, a list of the n + 1 states (initial state first)."""
    n_agents = np.asarray(pos).shape[0]
    state = (np.array(pos, dtype=np.float64), np.array(vel, dtype=np.float64),
             np.broadcast_to(np.asarray(lam_i, dtype=np.float64), (n_agents,)).copy(),
             np.broadcast_to(np.asarray(timer, dtype=np.float64), (n_agents,)).copy())
    hist = [state]
    for _ in range(n):
        state = step(*state, p, dt)
        if record:
            hist.append(state)
    return hist if record else state
