"""Where ``analyze`` takes a run's MSD, swirl weight and density map from: ``analysis.h5``
(measured during the run) or the GSD trajectory (measured now from its frames).

:class:`RunSources` serves one run folder (a :class:`~taichi_school.analysis.rundata.RunData`)
and one averaging window; it reads the trajectory once, from the window's start, and only
when a measurement needs it. Every source is a ``source`` argument: ``"online"``
(analysis.h5), ``"trajectory"``, or ``"auto"`` (online when recorded, else the trajectory).
What it cannot do is said in ``run.notes``. Lengths in r_e, times in tau0.
"""
from __future__ import annotations

import numpy as np

from .averages import WINDOW_RTOL, window_mask
from .rundata import RunData, has_trajectory, read_trajectory

__all__ = ["RunSources", "float_or_nan"]


def float_or_nan(x) -> float:
    """``float(x)``, or NaN when ``x`` is not a number (None, a string ...)."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return x


class RunSources:
    """The MSD, swirl weight and density map of ``run`` for the averaging ``window`` (start, end)."""

    def __init__(self, run: RunData, window):
        self.run = run
        self.window = window
        self._cache: dict = {}

    def online_msd(self):
        """The MSD of analysis.h5: {"lags" (n_lags,) tau0, "msd" (R, n_lags) r_e^2,
        "origins_from" tau0, "source" "online"}, or None when none was recorded."""
        m = (self.run.online or {}).get("msd")
        if not m or "msd" not in m or not int(m.get("n_samples", 0)):
            return None
        return {"lags": np.asarray(m["lags"], dtype=np.float64), "msd": np.asarray(m["msd"], dtype=np.float64),
                "origins_from": float_or_nan(m.get("t_first")), "source": "online"}

    def trajectory(self):
        """The GSD frames from the window's start (:func:`~.rundata.read_trajectory`), read
        once, or None (no trajectory, an unknown box, no frame; unreadable: with a note)."""
        if "trajectory" in self._cache:
            return self._cache["trajectory"]
        run, traj = self.run, None
        if has_trajectory(run.folder, run.R) and np.all(np.isfinite(run.L)):
            try:
                traj = read_trajectory(run.folder, run.R, run.L, t_min=self.window[0])
            except (OSError, ValueError, RuntimeError) as exc:
                run.notes.append(f"the trajectory cannot be read ({exc})")
                traj = None
            if traj is not None and traj["t"].size == 0:
                traj = None
        self._cache["trajectory"] = traj
        return traj

    def frames_in_window(self):
        """(t (K,), positions (K, R, N, 3), velocities (K, R, N, 3)) of the GSD frames in the
        window, or None when there are none."""
        traj = self.trajectory()
        if traj is None:
            return None
        mask = window_mask(traj["t"], self.window, rtol=WINDOW_RTOL)
        if not mask.any():
            return None
        return traj["t"][mask], traj["positions"][mask], traj["velocities"][mask]

    def trajectory_msd(self):
        """The direct MSD of c_z over every GSD frame from the window's start (origins every
        frame), as :meth:`online_msd` with source "trajectory", or None (3+ frames needed)."""
        from .trajectory import cluster_relative_heights, trajectory_msd
        if "msd" in self._cache:
            return self._cache["msd"]
        run, traj, out = self.run, self.trajectory(), None
        if traj is not None and traj["t"].size >= 3:
            try:
                c_z = cluster_relative_heights(traj["positions"], run.L)
                m = trajectory_msd(traj["t"], c_z, method="direct")
                out = {"lags": m["lags"], "msd": m["msd"], "origins_from": m["t_first"], "source": "trajectory"}
            except ValueError as exc:
                run.notes.append(f"no MSD from the trajectory: {exc}")
        self._cache["msd"] = out
        return out

    def msd(self, source: str):
        """The MSD Delta_z from ``source`` (:meth:`online_msd` or :meth:`trajectory_msd`), or None."""
        if source in ("auto", "online"):
            m = self.online_msd()
            if m is not None:
                return m
        if source in ("auto", "trajectory"):
            return self.trajectory_msd()
        return None

    def swirl(self, source: str):
        """(w (R,), source): the swirl weight w averaged over the window's records (analysis.h5)
        or frames (trajectory, :func:`~.trajectory.trajectory_swirl`); NaN and "none" without."""
        run = self.run
        on = (run.online or {}).get("swirl")
        if source in ("auto", "online") and on and np.size(on.get("t", [])):
            t = np.asarray(on["t"], dtype=np.float64)
            mask = window_mask(t, self.window, rtol=WINDOW_RTOL)
            if mask.any():
                return np.asarray(on["w"], dtype=np.float64)[mask].mean(axis=0), "online"
        if source in ("auto", "trajectory"):
            frames = self.frames_in_window()
            if frames is not None:
                from .trajectory import trajectory_swirl
                t, positions, velocities = frames
                return trajectory_swirl(positions, velocities, run.L).mean(axis=0), "trajectory"
        return np.full(run.R, np.nan), "none"

    def density(self, source: str):
        """The density map: {"counts" (R, n_x, n_z), "x_edges" (n_x + 1,), "z_edges" (n_z + 1,)
        [r_e], "source", "t_first", "t_last"}: analysis.h5's, or the trajectory's frames in
        the window binned with the run's ``analysis.density_*`` settings; None without."""
        run = self.run
        on = (run.online or {}).get("density")
        if source in ("auto", "online") and on and "counts" in on:
            return {"counts": np.asarray(on["counts"]), "x_edges": np.asarray(on["x_edges"]),
                    "z_edges": np.asarray(on["z_edges"]), "source": "online",
                    "t_first": float_or_nan(on.get("t_first")), "t_last": float_or_nan(on.get("t_last"))}
        if source in ("auto", "trajectory"):
            frames = self.frames_in_window()
            if frames is not None:
                from .trajectory import trajectory_density
                t, positions, velocities = frames
                cfg = (run.meta or {}).get("config") or {}
                a = cfg.get("analysis") or {}
                bins = a.get("density_bins", [60, 60])
                xr = a.get("density_x_range", [-15.0, 15.0])
                zr = a.get("density_z_range", [-15.0, 15.0])
                r_e = float(cfg.get("model", {}).get("r_e", 1.0))
                acc = trajectory_density(positions, velocities, run.L, xr, zr, tuple(bins), r_e=r_e)
                return {"counts": acc.counts, "x_edges": acc.x_edges, "z_edges": acc.z_edges,
                        "source": "trajectory", "t_first": float(t[0]), "t_last": float(t[-1])}
        return None
