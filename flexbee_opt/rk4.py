"""The classic fourth-order Runge-Kutta step, written once for every shooting method (NMPC, perching OCP).

Works on CasADi expressions and Functions alike (SX, MX, DM). The plant does not use it: it runs
CasADi's own integrators (cvodes, or ``rk`` with the same Butcher tableau).
"""

from __future__ import annotations


def rk4_states(rate, x, inputs: tuple, h, steps: int) -> list:
    """The states after each of ``steps`` RK4 steps of length ``h`` of x' = rate(x, *inputs), inputs held."""
    if int(steps) != steps or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    states, current = [], x
    for _ in range(int(steps)):
        k1 = rate(current, *inputs)
        k2 = rate(current + h / 2 * k1, *inputs)
        k3 = rate(current + h / 2 * k2, *inputs)
        k4 = rate(current + h * k3, *inputs)
        current = current + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        states.append(current)
    return states
