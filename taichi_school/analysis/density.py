"""Density f(x_P, z) on a vertical cross-section of a polarized school (Ito & Uchida, EPL).

docs/model.md §6.11: in the frame (x_P, y_P, z) with e_x^(P) the
normalised horizontal part of the polar order P and e_y^(P) = e_z x e_x^(P),
count the agents in the slab |e_y^(P) . c_i| < r_e/2 at
(x_P, z) = (e_x^(P) . c_i, c_{z,i}), histogram, time-average and normalise.
"""
from __future__ import annotations

import numpy as np

from ..engine.geometry import batched, batched_vectors

__all__ = ["DensityMapAccumulator", "polar_frame"]


def polar_frame(P) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame of the cross-section of a polarized school.

    e_x^(P) = (P_x, P_y, 0)/|(P_x, P_y)|, e_y^(P) = e_z x e_x^(P) = (-e_x,y, e_x,x, 0).

    Parameters
    ----------
    P : array_like, shape (3,) or (R, 3)
        Polar order [1].

    Returns
    -------
    e_x, e_y : numpy.ndarray, shape (3,) or (R, 3)
        Unit axes e_x^(P) and e_y^(P) [1]; 0 where ``valid`` is False.
    valid : bool or numpy.ndarray of bool, shape () or (R,)
        False where P has no horizontal part.
    """
    Pb, squeeze = batched_vectors(P, "P")
    horizontal = np.hypot(Pb[:, 0], Pb[:, 1])
    valid = horizontal > 0
    inv = np.divide(1.0, horizontal, out=np.zeros_like(horizontal), where=valid)
    e_x = np.stack([Pb[:, 0] * inv, Pb[:, 1] * inv, np.zeros_like(inv)], axis=-1)
    e_y = np.stack([-e_x[:, 1], e_x[:, 0], np.zeros_like(inv)], axis=-1)
    if squeeze:
        return e_x[0], e_y[0], valid[0]
    return e_x, e_y, valid


class DensityMapAccumulator:
    """Accumulates the cross-section histogram over snapshots (during a run or from a trajectory).

    Bins are half-open [low, high) except the last, which includes ``high``; agents
    outside the grid are not counted in the map but are counted in ``n_selected``.

    :meth:`add` takes one snapshot (or one per replica); the first call fixes
    whether counts are kept per replica, shape (R, n_x, n_z), or not,
    (n_x, n_z). Arrays are indexed [x_P bin, z bin] (transpose for imshow).
    A snapshot whose P has no horizontal part has no frame; it is skipped and
    counted in ``n_skipped``.

    Parameters
    ----------
    x_range, z_range : tuple of float (low, high)
        The grid [r_e] (x_P and z relative to r_G); increasing.
    bins : int or tuple of int (n_x, n_z), optional
        Bins per axis.
    r_e : float, optional
        Slab thickness unit [r_e] (the slab is |y_P| < r_e/2).

    Raises
    ------
    ValueError
        When a range is not increasing.
    """

    def __init__(self, x_range, z_range, bins=50, r_e: float = 1.0):
        self.x_edges = np.linspace(float(x_range[0]), float(x_range[1]),
                                   (bins if np.ndim(bins) == 0 else bins[0]) + 1)
        self.z_edges = np.linspace(float(z_range[0]), float(z_range[1]),
                                   (bins if np.ndim(bins) == 0 else bins[1]) + 1)
        if not (self.x_edges[-1] > self.x_edges[0] and self.z_edges[-1] > self.z_edges[0]):
            raise ValueError("x_range and z_range must be increasing")
        if self.x_edges.size < 2 or self.z_edges.size < 2:
            raise ValueError("need at least one bin per axis")
        self.r_e = float(r_e)
        self._counts: np.ndarray | None = None  # (R, n_x, n_z), R = 1 when not batched
        self._n_snapshots = self._n_skipped = self._n_selected = None  # (R,)
        self.batched: bool | None = None

    def _public(self, a):
        if a is None:
            return None
        return a if self.batched else a[0]

    @property
    def counts(self) -> np.ndarray | None:
        """Raw histogram counts, (n_x, n_z) or (R, n_x, n_z) (None before the first snapshot)."""
        return self._public(self._counts)

    @property
    def n_snapshots(self):
        """Snapshots added with a valid frame (per replica when batched)."""
        return self._public(self._n_snapshots)

    @property
    def n_skipped(self):
        """Snapshots skipped because P had no horizontal part."""
        return self._public(self._n_skipped)

    @property
    def n_selected(self):
        """Agent-snapshots inside the slab |y_P| < r_e/2 (on the grid or not)."""
        return self._public(self._n_selected)

    @property
    def shape(self) -> tuple[int, int]:
        """(n_x, n_z), the bins of the grid."""
        return self.x_edges.size - 1, self.z_edges.size - 1

    @property
    def cell_area(self) -> float:
        """dx_P dz of one grid cell, r_e^2."""
        return float((self.x_edges[1] - self.x_edges[0]) * (self.z_edges[1] - self.z_edges[0]))

    def add(self, c, P) -> None:
        """Add one snapshot (or one per replica).

        Parameters
        ----------
        c : array_like, shape (N, 3) or (R, N, 3)
            Cluster-relative positions [r_e].
        P : array_like, shape (3,) or (R, 3)
            Polar order [1].

        Raises
        ------
        ValueError
            When the replicas of ``c`` and ``P`` differ or the shape does not match
            earlier snapshots'.
        """
        cb, squeeze = batched(c, "c")
        Pb, _ = batched_vectors(P, "P")
        R, N, _ = cb.shape
        if Pb.shape[0] != R:
            raise ValueError(f"P has {Pb.shape[0]} replicas, c has {R}")
        if self.batched is None:
            self.batched = not squeeze
            self._counts = np.zeros((R, *self.shape), dtype=np.int64)
            self._n_snapshots = np.zeros(R, dtype=np.int64)
            self._n_skipped = np.zeros(R, dtype=np.int64)
            self._n_selected = np.zeros(R, dtype=np.int64)
        if self._counts.shape[0] != R or self.batched == squeeze:
            raise ValueError(f"snapshot shape {np.shape(c)} does not match earlier snapshots")
        e_x, e_y, valid = polar_frame(Pb)
        x_p = np.einsum("rni,ri->rn", cb, e_x)
        y_p = np.einsum("rni,ri->rn", cb, e_y)
        z = cb[..., 2]
        selected = (np.abs(y_p) < self.r_e / 2) & valid[:, None]
        nx, nz = self.shape
        ix = np.searchsorted(self.x_edges, x_p, side="right") - 1
        iz = np.searchsorted(self.z_edges, z, side="right") - 1
        ix = np.where(x_p == self.x_edges[-1], nx - 1, ix)
        iz = np.where(z == self.z_edges[-1], nz - 1, iz)
        inside = selected & (ix >= 0) & (ix < nx) & (iz >= 0) & (iz < nz)
        replica = np.broadcast_to(np.arange(R)[:, None], ix.shape)
        flat = (replica[inside] * nx + ix[inside]) * nz + iz[inside]
        self._counts += np.bincount(flat, minlength=R * nx * nz).reshape(R, nx, nz)
        self._n_snapshots += valid
        self._n_skipped += ~valid
        self._n_selected += selected.sum(axis=1)

    def result(self, normalization: str = "probability") -> np.ndarray:
        """Time-averaged, normalised map f[x_P bin, z bin].

        Parameters
        ----------
        normalization : {"probability", "number_density"}, optional
            - "probability" (default): f = counts / (sum(counts) dx dz), in
              r_e^-2, so that sum f dx dz = 1 over the grid area (a probability
              density of (x_P, z) for agents in the slab and on the grid);
              0 everywhere if nothing was counted.
            - "number_density": f = counts / (n_snapshots dx dz r_e), the mean
              number of agents per unit volume (r_e^-3) in the slab, i.e. the
              local number density of the school on the cross-section.

        Returns
        -------
        numpy.ndarray, shape (n_x, n_z) or (R, n_x, n_z)
            f [r_e^-2] or [r_e^-3].

        Raises
        ------
        ValueError
            When no snapshot was added or ``normalization`` is unknown.
        """
        if self._counts is None:
            raise ValueError("no snapshot was added")
        counts = self._counts.astype(np.float64)
        if normalization == "probability":
            total = counts.sum(axis=(1, 2), keepdims=True)
            f = np.divide(counts, total * self.cell_area, out=np.zeros_like(counts), where=total > 0)
        elif normalization == "number_density":
            snaps = self._n_snapshots.astype(np.float64)[:, None, None]
            f = np.divide(counts, snaps * self.cell_area * self.r_e, out=np.zeros_like(counts), where=snaps > 0)
        else:
            raise ValueError(f"normalization must be 'probability' or 'number_density', got {normalization!r}")
        return f if self.batched else f[0]

    def state_dict(self) -> dict[str, np.ndarray]:
        """Grid, counts and snapshot counters as arrays (for a checkpoint).

        Returns
        -------
        dict of str to numpy.ndarray
            What :meth:`from_state_dict` takes.

        Raises
        ------
        ValueError
            When no snapshot was added.
        """
        if self._counts is None:
            raise ValueError("no snapshot was added")
        return {"x_edges": self.x_edges, "z_edges": self.z_edges, "r_e": np.array(self.r_e),
                "counts": self._counts, "n_snapshots": self._n_snapshots, "n_skipped": self._n_skipped,
                "n_selected": self._n_selected, "batched": np.array(self.batched)}

    @classmethod
    def from_state_dict(cls, state) -> "DensityMapAccumulator":
        """Rebuild an accumulator from :meth:`state_dict`'s output.

        Parameters
        ----------
        state : mapping of str to array_like
            A :meth:`state_dict` (e.g. the arrays of an .npz checkpoint).

        Returns
        -------
        DensityMapAccumulator
            In the state it was saved in.
        """
        x_edges, z_edges = np.asarray(state["x_edges"]), np.asarray(state["z_edges"])
        obj = cls((x_edges[0], x_edges[-1]), (z_edges[0], z_edges[-1]), (x_edges.size - 1, z_edges.size - 1),
                  float(state["r_e"]))
        obj.x_edges, obj.z_edges = x_edges.copy(), z_edges.copy()
        obj._counts = np.array(state["counts"], dtype=np.int64)
        obj._n_snapshots = np.array(state["n_snapshots"], dtype=np.int64)
        obj._n_skipped = np.array(state["n_skipped"], dtype=np.int64)
        obj._n_selected = np.array(state["n_selected"], dtype=np.int64)
        obj.batched = bool(state["batched"])
        return obj
