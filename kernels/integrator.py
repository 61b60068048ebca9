"""Classical fourth-order Runge-Kutta bookkeeping, for any vector quantity.

The integrator knows nothing of fish: a caller evaluates the derivative k_s
of y at the stage input and calls :func:`rk4_stage` to get the next stage
input (or, after the fourth stage, the new value) and the running weighted sum

    y(t + dt) = y + dt (k_1 + 2 k_2 + 2 k_3 + k_4) / 6,
    stage inputs y + dt/2 k_1, y + dt/2 k_2, y + dt k_3.
"""
import taichi as ti


@ti.func
def rk4_stage(stage: ti.i32, y0, k, weighted_sum, dt):
    """One RK4 stage (``stage`` in 0..3) for a value ``y0`` with derivative ``k``.

    ``weighted_sum`` is the sum of the previous stages' w_s k_s (ignored at
    stage 0), with w = (1/6, 1/3, 1/3, 1/6). Returns (next, weighted_sum):
    ``next`` is the input of stage + 1, or y(t + dt) after stage 3.
    """
    # Selects, not branches (a vector assigned under an ``if`` is kept in memory); each
    # value is the one the branch would give, bit for bit.
    weight = ti.select((stage == 0) | (stage == 3), 1.0 / 6.0, 1.0 / 3.0)
    weighted_sum = ti.select(stage == 0, weight * k, weighted_sum + weight * k)
    next_value = ti.select(stage < 2, y0 + 0.5 * dt * k,
                           ti.select(stage == 2, y0 + dt * k, y0 + dt * weighted_sum))
    return next_value, weighted_sum
