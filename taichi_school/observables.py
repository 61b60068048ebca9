"""Per-snapshot measurements of a fish school, in NumPy (float64).

The definitions are those of S. Ito and N. Uchida, "Emergence of a giant rotating cluster of
fish in three dimensions by local interactions", J. Phys. Soc. Jpn. 91, 064806 (2022),
arXiv:2106.05892, and S. Ito and N. Uchida, "Effect of gravitational field on collective
motion of fish" (EPL); see ``docs/model.md`` §6 "Measurements".

Units: lengths in r_e (1.5 body lengths), times in tau0, speeds in r_e/tau0.

Shapes: every function accepts one snapshot, positions ``(N, 3)``, or a batch of R independent
replicas, ``(R, N, 3)``, and returns its result with a leading R axis only when it was given
one. ``L`` is the periodic box ``(L_x, L_y, L_z)`` (a scalar means a cubic box). Positions may
be wrapped in the box or unwrapped (continuous); every measurement uses minimum-image
displacements, so both give the same answer. An array of another shape is a ValueError.

Everything is vectorised over replicas; the run loop calls :func:`observe` on host arrays at
observe time. :data:`OBSERVABLES` is the one table of what :func:`observe` returns,
``observables.h5`` records and ``taichi-school analyze`` averages: name, function, units,
formula, dims and analyze columns.

Degenerate states never produce NaN: an agent with zero velocity (no heading) or at zero
distance from the centre contributes 0 to P and M, and when M = 0 exactly the vortex axis is
undefined and e_z is used in its place (this affects R_o and Theta_z only).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Callable

import numpy as np

from .clusters import check_link_distance, cluster_counts, cluster_labels, clusters
from .engine.geometry import (
    batched,
    batched_vectors,
    box_lengths,
    centre_and_relative,
    minimum_image,
    periodic_centre_of_mass,
    relative_positions,
    unbatch,
)

__all__ = [
    "THETA_0",
    "OBSERVABLES",
    "Observable",
    "WindowMean",
    "SchoolState",
    "OBSERVABLE_METADATA",
    "minimum_image",
    "periodic_centre_of_mass",
    "relative_positions",
    "polar_order",
    "rotational_order",
    "vortex_axis",
    "outer_radius",
    "inertia_sizes",
    "vortex_axis_angle",
    "clusters",
    "cluster_labels",
    "observe",
]

#: Long-time mean of |Theta_z| for a vortex axis that wanders uniformly over
#: the sphere: E|theta_z/pi - 1/2| with cos(theta_z) uniform on [-1, 1],
#: = 1/2 - 1/pi (about 0.182). A vertical axis gives 1/2.
THETA_0 = 0.5 - 1.0 / math.pi

_E_Z = np.array([0.0, 0.0, 1.0])


def _safe_inverse(x: np.ndarray) -> np.ndarray:
    """1/x where x > 0, else 0 (a missing direction contributes nothing)."""
    return np.divide(1.0, x, out=np.zeros_like(x), where=x > 0)


def _unit_axes(M: np.ndarray) -> np.ndarray:
    """M/|M| for (R, 3) M, with e_z where |M| = 0."""
    norm = np.linalg.norm(M, axis=-1, keepdims=True)
    return np.where(norm > 0, M * _safe_inverse(norm), _E_Z)


# --------------------------------------------------------------------------- order parameters
def polar_order(velocities) -> np.ndarray:
    """Polar order vector P = (1/N) sum_i v_i/|v_i| (Ito & Uchida; docs/model.md §6).

    Parameters
    ----------
    velocities : array_like
        (N, 3) or (R, N, 3), in r_e/tau0.

    Returns
    -------
    numpy.ndarray
        (3,) or (R, 3), dimensionless, |P| <= 1; |P| = 1 for an aligned school. An agent
        with v_i = 0 has no heading and contributes 0.
    """
    v, squeeze = batched(velocities, "velocities")
    inv_speed = _safe_inverse(np.sqrt(np.einsum("rni,rni->rn", v, v)))
    P = np.einsum("rni,rn->ri", v, inv_speed) / v.shape[1]
    return unbatch(P, squeeze)


def rotational_order(c, velocities) -> np.ndarray:
    """Rotational order vector M = (1/N) sum_i (c_i x v_i)/(|c_i| |v_i|) (Ito & Uchida).

    Parameters
    ----------
    c : array_like
        Cluster-relative positions (N, 3) or (R, N, 3), in r_e (see
        :func:`relative_positions`).
    velocities : array_like
        The shape of ``c``, in r_e/tau0.

    Returns
    -------
    numpy.ndarray
        (3,) or (R, 3), dimensionless, |M| <= 1; a rigid ring rotating
        counter-clockwise about +e_z (seen from above) gives M = +e_z. Agents with
        c_i = 0 or v_i = 0 contribute 0.
    """
    c, squeeze = batched(c, "c")
    v, _ = batched(velocities, "velocities")
    if v.shape != c.shape:
        raise ValueError(f"c {c.shape} and velocities {v.shape} differ in shape")
    weight = _safe_inverse(np.sqrt(np.einsum("rni,rni->rn", c, c) * np.einsum("rni,rni->rn", v, v)))
    cx, cy, cz = c[..., 0], c[..., 1], c[..., 2]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    M = np.stack(
        [
            np.einsum("rn,rn->r", cy * vz - cz * vy, weight),
            np.einsum("rn,rn->r", cz * vx - cx * vz, weight),
            np.einsum("rn,rn->r", cx * vy - cy * vx, weight),
        ],
        axis=-1,
    ) / c.shape[1]
    return unbatch(M, squeeze)


def vortex_axis(M) -> np.ndarray:
    """Unit vortex axis M/|M|; e_z where |M| = 0 (axis undefined).

    Parameters
    ----------
    M : array_like
        Rotational order vectors (3,) or (R, 3) (:func:`rotational_order`).

    Returns
    -------
    numpy.ndarray
        (3,) or (R, 3), unit vectors.
    """
    Mb, squeeze = batched_vectors(M, "M")
    return unbatch(_unit_axes(Mb), squeeze)


def outer_radius(c, M) -> np.ndarray:
    """Outer radius R_o = max_i |c_i,perp|, c_i,perp the part of c_i perpendicular to M.

    |c_perp|^2 = |c|^2 - (c . m)^2 with m = M/|M| (m = e_z when |M| = 0) (Ito & Uchida).

    Parameters
    ----------
    c : array_like
        Cluster-relative positions (N, 3) or (R, N, 3), in r_e.
    M : array_like
        Rotational order vectors (3,) or (R, 3).

    Returns
    -------
    numpy.ndarray
        () or (R,), in r_e.
    """
    c, squeeze = batched(c, "c")
    Mb, _ = batched_vectors(M, "M")
    m = _unit_axes(Mb)
    along = np.einsum("rni,ri->rn", c, m)
    perp2 = np.einsum("rni,rni->rn", c, c) - along * along
    R_o = np.sqrt(np.maximum(perp2.max(axis=1), 0.0))
    return unbatch(R_o, squeeze)


def inertia_sizes(c) -> tuple[np.ndarray, np.ndarray]:
    """Sizes along the principal axes of the inertia tensor (Ito & Uchida).

    I_{mu nu} = sum_i (|c_i|^2 delta_{mu nu} - c_{i,mu} c_{i,nu}), with
    eigenvalues I_1 >= I_2 >= I_3 and unit eigenvectors u_1, u_2, u_3;
    S_a = max_i |c_i . u_a|. S_3 is the semi-major axis of a rod and the
    outer radius of a torus.

    Parameters
    ----------
    c : array_like
        Cluster-relative positions (N, 3) or (R, N, 3), in r_e.

    Returns
    -------
    sizes : numpy.ndarray
        (3,) or (R, 3): (S_1, S_2, S_3), in r_e.
    axes : numpy.ndarray
        (3, 3) or (R, 3, 3), dimensionless, with ``axes[..., a, :] = u_a`` (rows). Each
        u_a's sign is fixed so that its component of largest magnitude is positive.
        Degenerate eigenvalues (e.g. a sphere) leave the axes within their eigenspace
        arbitrary.
    """
    c, squeeze = batched(c, "c")
    second = np.matmul(c.transpose(0, 2, 1), c)  # sum_i c_mu c_nu, (R, 3, 3)
    trace = np.trace(second, axis1=1, axis2=2)
    inertia = trace[:, None, None] * np.eye(3) - second
    _, vectors = np.linalg.eigh(inertia)  # ascending eigenvalues, columns
    axes = vectors[:, :, ::-1].transpose(0, 2, 1).copy()  # rows u_1 (largest I) .. u_3
    biggest = np.take_along_axis(axes, np.abs(axes).argmax(axis=2)[..., None], axis=2)
    axes *= np.where(biggest < 0, -1.0, 1.0)
    sizes = np.abs(np.matmul(c, axes.transpose(0, 2, 1))).max(axis=1)
    return unbatch(sizes, squeeze), unbatch(axes, squeeze)


def vortex_axis_angle(M) -> np.ndarray:
    """Vortex-axis angle Theta_z = theta_z/pi - 1/2, theta_z = arccos(M_z/|M|) (Ito & Uchida).

    theta_z in [0, pi] is the angle between M and e_z, so Theta_z is in
    [-1/2, 1/2]: -1/2 for M along +e_z (counter-clockwise rotation seen from
    above), +1/2 for M along -e_z (clockwise), 0 for a horizontal axis.
    For a randomly wandering axis the long-time mean of |Theta_z| is
    :data:`THETA_0`. When |M| = 0 the axis is taken as e_z (Theta_z = -1/2).

    Parameters
    ----------
    M : array_like
        Rotational order vectors (3,) or (R, 3).

    Returns
    -------
    numpy.ndarray
        () or (R,), dimensionless, in [-1/2, 1/2].
    """
    Mb, squeeze = batched_vectors(M, "M")
    cos_theta = np.clip(_unit_axes(Mb)[:, 2], -1.0, 1.0)
    Theta = np.arccos(cos_theta) / np.pi - 0.5
    return unbatch(Theta, squeeze)


# --------------------------------------------------------------------------- the table of observables

class SchoolState:
    """One recorded state of R replicas of N agents, the input of every :data:`OBSERVABLES` function.

    The intermediate results (``centre``, ``c``, ``P``, ``M``, ``inertia``, ``clusters``) are
    computed once, on first use, and shared by the observables.

    Parameters
    ----------
    x : numpy.ndarray
        Positions (R, N, 3), in r_e, wrapped or unwrapped.
    v : numpy.ndarray
        Velocities (R, N, 3), in r_e/tau0.
    L : numpy.ndarray
        The box lengths (3,), in r_e.
    link_distance : float
        The link distance of :func:`clusters`, in r_e.
    attraction, neighbour_counts : array_like, optional
        Lambda_i and |L_i|, (R, N) or R * N values each; None when :func:`observe` was not given it.

    Attributes
    ----------
    R, N : int
        The numbers of replicas and agents.
    attraction, neighbour_counts : numpy.ndarray or None
        (R, N) float64, or None when not given.
    """

    def __init__(self, x, v, L, link_distance, attraction=None, neighbour_counts=None):
        self.x, self.v, self.L, self.link_distance = x, v, L, link_distance
        self.R, self.N, _ = x.shape
        self.attraction = (None if attraction is None
                           else np.asarray(attraction, dtype=np.float64).reshape(self.R, self.N))
        self.neighbour_counts = (None if neighbour_counts is None
                                 else np.asarray(neighbour_counts, dtype=np.float64).reshape(self.R, self.N))

    @cached_property
    def _centre_and_c(self):
        return centre_and_relative(self.x, self.L)

    @property
    def centre(self) -> np.ndarray:
        """r_G (R, 3), in r_e: the periodic centre of mass (:func:`periodic_centre_of_mass`)."""
        return self._centre_and_c[0]

    @property
    def c(self) -> np.ndarray:
        """c_i = mi(r_i - r_G) (R, N, 3), in r_e (:func:`relative_positions`)."""
        return self._centre_and_c[1]

    @cached_property
    def P(self) -> np.ndarray:
        """The polar order vector (R, 3), dimensionless (:func:`polar_order`)."""
        return polar_order(self.v)

    @cached_property
    def M(self) -> np.ndarray:
        """The rotational order vector (R, 3), dimensionless (:func:`rotational_order`)."""
        return rotational_order(self.c, self.v)

    @cached_property
    def inertia(self) -> tuple[np.ndarray, np.ndarray]:
        """(sizes (R, 3) in r_e, axes (R, 3, 3)) of :func:`inertia_sizes`."""
        return inertia_sizes(self.c)

    @cached_property
    def clusters(self) -> tuple[np.ndarray, np.ndarray]:
        """(n_clusters (R,) int, largest_fraction (R,)) of :func:`clusters`."""
        return cluster_counts(self.x, self.L, self.link_distance)


@dataclass(frozen=True)
class WindowMean:
    """How ``taichi-school analyze`` reports an observable: its mean over the averaging window.

    mean X = (1/K) sum_k X(t_k) and std X = sqrt((1/K) sum_k (X(t_k) - mean X)^2) over the K
    records in the window (docs/model.md §6.9, :func:`taichi_school.analysis.window_mean`).
    A window mean that is not finite excludes its sample from p_m and the group means
    (docs/model.md §6.9).

    Attributes
    ----------
    column : str
        The name of the mean in the rows (CSV and JSON) and, with ``_std`` and ``_n``, of
        its mean, standard deviation and count over the used samples of a group.
    description : str
        The JSON's ``descriptions`` entry.
    units : str or None
        The JSON's ``units`` entry (None: the observable's units).
    of : {"value", "abs"}
        ``"value"`` averages X, ``"abs"`` averages |X|.
    component : int or None
        For a vector observable ((R, 3) per record), the index of the component
        averaged; None for a scalar one.
    std : bool
        Whether the rows also hold ``<column>_std``, the time standard deviation.
    label : str or None
        Header in the printed tables (None: ``column``).
    in_group_table : bool
        Whether the printed group table shows it (as mean +- std).
    after_msd : bool
        Where its columns stand in the rows and group tables: next to P, M, R_o and S_a,
        before the rotating/single-cluster and MSD-fit columns (False, the default), or
        after the MSD fit, like |Theta_z| (True).

    Raises
    ------
    ValueError
        ``of`` is neither "value" nor "abs".
    """
    column: str
    description: str
    units: str | None = None
    of: str = "value"
    component: int | None = None
    std: bool = True
    label: str | None = None
    in_group_table: bool = True
    after_msd: bool = False

    def __post_init__(self):
        if self.of not in ("value", "abs"):
            raise ValueError(f"WindowMean.of must be 'value' or 'abs', got {self.of!r}")


@dataclass(frozen=True)
class Observable:
    """One per-snapshot measurement: a row of :data:`OBSERVABLES`.

    Attributes
    ----------
    name : str
        Its key in :func:`observe`'s result and its dataset in ``observables.h5``.
    compute : callable
        ``compute(s) -> array`` for a :class:`SchoolState` ``s``, with a leading replica
        axis: (R,) or (R, ...).
    units, formula : str
        The dataset's ``units`` and ``formula`` attributes (docs/model.md §6).
    dims : tuple of str
        Names of the axes after the replica axis (``("component",)`` for (R, 3)); the
        dataset's ``dims`` attribute is ``"t, replica"`` followed by them.
    needs : str or None
        ``"attraction"`` or ``"neighbour_counts"`` when it needs that optional input of
        :func:`observe` (and is left out without it); None otherwise.
    analyze : tuple of WindowMean
        How ``taichi-school analyze`` reports it (one per column; empty: not reported).
    """
    name: str
    compute: Callable[[SchoolState], np.ndarray]
    units: str
    formula: str
    dims: tuple[str, ...] = ()
    needs: str | None = None
    analyze: tuple[WindowMean, ...] = ()

    @property
    def dataset_dims(self) -> str:
        """The ``dims`` attribute of its ``observables.h5`` dataset (T records, R replicas)."""
        return ", ".join(("t", "replica") + tuple(self.dims))


_VECTOR = ("component",)

OBSERVABLES: tuple[Observable, ...] = (
    Observable("P", lambda s: s.P, "1",
               "P = (1/N) sum_i v_i/|v_i| (polar order vector; v_i = 0 contributes 0)", _VECTOR),
    Observable("P_abs", lambda s: np.linalg.norm(s.P, axis=-1), "1", "P = |P|",
               analyze=(WindowMean("P", "mean polar order |P|"),)),
    Observable("M", lambda s: s.M, "1",
               "M = (1/N) sum_i (c_i x v_i)/(|c_i| |v_i|), c_i = mi(r_i - r_G) (rotational order vector)",
               _VECTOR),
    Observable("M_abs", lambda s: np.linalg.norm(s.M, axis=-1), "1", "M = |M|",
               analyze=(WindowMean("M", "mean rotational order |M|"),)),
    Observable("R_o", lambda s: outer_radius(s.c, s.M), "r_e",
               "R_o = max_i |c_i - (c_i . m) m|, m = M/|M| (e_z if M = 0)",
               analyze=(WindowMean("R_o", "mean outer radius R_o"),)),
    Observable("S", lambda s: s.inertia[0], "r_e",
               "S_a = max_i |c_i . u_a|, u_a eigenvectors of I = sum_i (|c_i|^2 1 - c_i c_i^T), I_1 >= I_2 >= I_3",
               _VECTOR,
               analyze=(WindowMean("S_1", "mean size S_1", component=0, std=False, in_group_table=False),
                        WindowMean("S_2", "mean size S_2", component=1, std=False, in_group_table=False),
                        WindowMean("S_3", "mean size S_3", component=2, std=False))),
    Observable("axes", lambda s: s.inertia[1], "1",
               "axes[a] = u_a, unit eigenvectors of the inertia tensor for I_1 >= I_2 >= I_3 "
               "(sign: largest-magnitude component positive)", ("axis", "component")),
    Observable("Theta_z", lambda s: vortex_axis_angle(s.M), "1",
               "Theta_z = arccos(M_z/|M|)/pi - 1/2 in [-1/2, 1/2] (M = 0: axis e_z)",
               analyze=(WindowMean("abs_Theta_z", "mean |Theta_z| of the vortex axis", of="abs",
                                   label="|Theta_z|", after_msd=True),)),
    Observable("centre_of_mass", lambda s: s.centre, "r_e",
               "r_G with sum_i mi(r_i - r_G) = 0 (circular mean, refined), image nearest "
               "the mean of the given coordinates", _VECTOR),
    Observable("n_clusters", lambda s: s.clusters[0], "1",
               "number of connected components of the graph linking |mi(r_i - r_j)| <= link_distance"),
    Observable("largest_cluster_fraction", lambda s: s.clusters[1], "1",
               "(agents in the largest cluster)/N"),
    Observable("attraction_on_fraction", lambda s: np.count_nonzero(s.attraction > 0, axis=1) / s.N, "1",
               "(1/N) #{i : Lambda_i > 0}", needs="attraction"),
    Observable("mean_neighbour_count", lambda s: s.neighbour_counts.mean(axis=1), "1",
               "(1/N) sum_i |L_i|", needs="neighbour_counts"),
)
"""The one table of per-snapshot observables (docs/model.md §6.1-6.8), in the order of
:func:`observe`'s result and of the datasets of ``observables.h5``; the analyze columns of the
observables come from each row's ``analyze`` (:class:`WindowMean`).

A new observable is one function of a :class:`SchoolState` and one row here: it is then
computed by :func:`observe`, recorded in ``observables.h5`` (with its units, formula and dims)
and, with a :class:`WindowMean`, averaged by ``taichi-school analyze`` (rows, groups, CSV,
JSON and the printed tables). Readers take this table when they are called, so a test may
monkeypatch a row in."""

OBSERVABLE_METADATA: dict[str, dict[str, str]] = {o.name: {"units": o.units, "formula": o.formula}
                                                  for o in OBSERVABLES}
"""Units and formula of every key of :func:`observe` (from :data:`OBSERVABLES`, as it was at
import), for HDF5 attributes. Lengths are in r_e, times in tau0 (Ito & Uchida's units)."""


def observe(positions, velocities, L, link_distance, attraction=None,
            neighbour_counts=None) -> dict[str, np.ndarray]:
    """Every per-snapshot observable at once (Ito & Uchida; docs/model.md §6).

    Parameters
    ----------
    positions : array_like
        (N, 3) or (R, N, 3), in r_e, wrapped or unwrapped.
    velocities : array_like
        The shape of ``positions``, in r_e/tau0.
    L : array_like
        The box lengths, (3,) or a number, in r_e.
    link_distance : float
        The link distance of :func:`clusters`, in r_e (r_a by default in a run).
    attraction, neighbour_counts : array_like, optional
        Lambda_i and |L_i|, (N,) or (R, N) each.

    Returns
    -------
    dict of str to numpy.ndarray
        One entry per row of :data:`OBSERVABLES`, in its order (a row that ``needs`` an
        optional input only when it is given), with a leading R axis only when one was
        given: "P" (R, 3), "P_abs" (R,), "M" (R, 3), "M_abs" (R,), "R_o" (R,), "S" (R, 3),
        "axes" (R, 3, 3), "Theta_z" (R,), "centre_of_mass" (R, 3), "n_clusters" (R,) int,
        "largest_cluster_fraction" (R,), and when given "attraction_on_fraction" (R,) and
        "mean_neighbour_count" (R,). Units and formulas are in the table.
    """
    x, squeeze = batched(positions, "positions")
    v, _ = batched(velocities, "velocities")
    if v.shape != x.shape:
        raise ValueError(f"positions {x.shape} and velocities {v.shape} differ in shape")
    s = SchoolState(x, v, box_lengths(L), check_link_distance(link_distance), attraction, neighbour_counts)
    result = {o.name: o.compute(s) for o in OBSERVABLES if o.needs is None or getattr(s, o.needs) is not None}
    if squeeze:
        result = {key: value[0] for key, value in result.items()}
    return result
