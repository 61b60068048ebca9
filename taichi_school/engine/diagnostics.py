"""Eq. (1) and the neighbour sets of the current state, read back from the diagnostic
kernel (``kernels/step.py`` ``diagnose``): the methods of
:class:`~taichi_school.engine.simulation.Simulation` that evaluate the state without
stepping it.
"""
from __future__ import annotations

import numpy as np

#: The terms of Eq. (1), in the order of the equation (``docs/model.md`` §1).
TERM_NAMES = ("self_propulsion", "alignment", "repulsion", "attraction", "gravity")


class Diagnostics:
    """The diagnostic methods of a Simulation (a mixin: it uses the Simulation's fields,
    grid, model constants and kernels)."""

    def _diagnose(self, kernel=None):
        """Run a diagnostic kernel (default ``diagnose``) on the current state; returns the
        batch's DiagnosticFields."""
        school = self._school
        kernel = kernel or self._kernels.diagnose
        kernel(school.fields, school.work, school.cells, school.replica, self.grid, self.model,
               self.capacity, school.diagnostics)
        return school.diagnostics

    def acceleration_terms(self) -> dict:
        """Each term of Eq. (1) divided by tau0, for the current state and Lambda_i.

        Computed by the diagnostic kernel from the term functions the stepping kernels
        use (``kernels/forces.py``); the timer is not advanced.

        Returns
        -------
        dict
            :data:`TERM_NAMES` -> (R, N, 3) array, r_e/tau0^2: self-propulsion,
            alignment, repulsion, attraction, gravity.
        """
        terms = self._diagnose().terms.to_numpy()
        return {name: terms[k] for k, name in enumerate(TERM_NAMES)}

    def acceleration(self) -> np.ndarray:
        """dv/dt of Eq. (1) for the current state and Lambda_i (the timer is not advanced).

        The terms of :meth:`acceleration_terms` summed by the one function the stepping
        stages use (``kernels/forces.py`` ``acceleration``), in a diagnostic kernel: the
        derivative stage 0 of the next step would take, up to the timer rule.

        Returns
        -------
        numpy.ndarray
            (R, N, 3), r_e/tau0^2.
        """
        return self._diagnose(self._kernels.diagnose_acceleration).acceleration.to_numpy()

    def neighbour_lists(self):
        """L_i and |L_i| for the current state.

        Returns
        -------
        indices : numpy.ndarray
            (R, N, K) int32, K the largest N_u of the batch: L_i sorted by distance then
            index, padded with -1.
        counts : numpy.ndarray
            (R, N) int32: |L_i|.
        """
        d = self._diagnose()
        return d.neighbour_index.to_numpy(), d.neighbour_count.to_numpy()

    def attraction_shell_sizes(self) -> np.ndarray:
        """|A_i| = #{j : r_e < |r_ij| <= r_a} for the current state.

        Returns
        -------
        numpy.ndarray
            (R, N) int32.
        """
        return self._diagnose().shell_size.to_numpy()
