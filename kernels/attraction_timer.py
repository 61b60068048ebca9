"""The attraction timer Lambda_i(t) of Ito & Uchida (screening inside a cluster).

While off, an agent with fewer than N_u neighbours within r_e switches on
(Lambda_i = lambda) for a period tau; when a period ends it switches off if it
has N_u neighbours and otherwise renews for another tau. Evaluated once per
step from the state at the start of the step. ``timer`` is the time left in
the running period; a period has ended when less than dt/2 is left, so an
agent stays on for round(tau/dt) steps per period.
"""
import taichi as ti


@ti.func
def attraction_timer_rule(neighbour_count: ti.i32, N_u: ti.i32, lambda_, strength, timer,
                          model: ti.template()):
    """Lambda_i and the time left in its period after the start-of-step decision."""
    if timer < 0.5 * model.dt:
        if neighbour_count < N_u:
            strength = lambda_
            timer = model.tau
        else:
            strength = 0.0
            timer = 0.0
    return strength, timer


@ti.func
def attraction_timer_advance(timer, model: ti.template()):
    """The time left after one step of dt (never below 0)."""
    return ti.max(timer - model.dt, 0.0)
