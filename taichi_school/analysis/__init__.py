"""Analysis of recorded runs: the measurements of Ito & Uchida in NumPy.

S. Ito and N. Uchida, "Effect of gravitational field on collective motion of
fish" (EPL), and J. Phys. Soc. Jpn. 91, 064806 (2022), arXiv:2106.05892;
formulas in ``docs/model.md`` §6 "Measurements". Lengths in r_e, times in tau0.

- :mod:`.averages`: window and ensemble averages, the rotating criterion and p_m;
- :mod:`.msd`: vertical MSD (online multiple-tau and offline direct) and its power-law fit;
- :mod:`.vortex`: mean |Theta_z| and THETA_0;
- :mod:`.density`: the cross-section density map of a polarized school;
- :mod:`.cylinder`: the rotating-cylinder theory M = w Psi(h/2a);
- :mod:`.trajectory`: the same measurements from a run's GSD frames.

``taichi-school analyze`` and ``plot`` are built on :mod:`.rundata` (the one reader of run
folders), :mod:`.sources` (MSD, swirl weight and density map from analysis.h5 or the
trajectory), :mod:`.table` (rows and groups; its window means come from
:data:`taichi_school.observables.OBSERVABLES`), :mod:`.report` (CSV, JSON, printed tables)
and :mod:`.plots` (figures).
"""
from .averages import (
    DEFAULT_WINDOW,
    ensemble_mean,
    is_rotating,
    kept_single_cluster,
    rotating_fraction,
    window_mask,
    window_mean,
)
from .cylinder import (
    mean_swirl_weight,
    predicted_M,
    psi,
    radial_tangential_velocities,
    swirl_weight,
)
from .density import DensityMapAccumulator, polar_frame
from .msd import MultipleTauCorrelator, PowerLawFit, direct_msd, fit_power_law
from .vortex import THETA_0, mean_abs_theta, vortex_axis_angle

__all__ = [
    "DEFAULT_WINDOW", "window_mask", "window_mean", "ensemble_mean", "is_rotating",
    "kept_single_cluster", "rotating_fraction",
    "MultipleTauCorrelator", "direct_msd", "fit_power_law", "PowerLawFit",
    "THETA_0", "mean_abs_theta", "vortex_axis_angle",
    "DensityMapAccumulator", "polar_frame",
    "psi", "swirl_weight", "radial_tangential_velocities", "mean_swirl_weight", "predicted_M",
]
