"""Fixed-step integrators of x' = f(x, u) with u held over the step.

The state x = (q1, q2, q1', q2') is a tuple of four floats (rad, rad/s); the
step functions allocate no numpy arrays so that they can run at 1 kHz.
"""

from __future__ import annotations

from typing import Callable

State = tuple[float, float, float, float]
Derivative = Callable[[float, float, float, float, float], State]

__all__ = ['INTEGRATORS', 'State', 'euler_step', 'rk4_step']


def euler_step(f: Derivative, x: State, u: float, dt: float) -> State:
    """Explicit Euler: x + dt f(x, u)."""
    d0, d1, d2, d3 = f(x[0], x[1], x[2], x[3], u)
    return (x[0] + dt * d0, x[1] + dt * d1, x[2] + dt * d2, x[3] + dt * d3)


def rk4_step(f: Derivative, x: State, u: float, dt: float) -> State:
    """Classical fourth-order Runge-Kutta with a zero-order-hold input."""
    x0, x1, x2, x3 = x
    h = 0.5 * dt
    k1 = f(x0, x1, x2, x3, u)
    k2 = f(x0 + h * k1[0], x1 + h * k1[1], x2 + h * k1[2], x3 + h * k1[3], u)
    k3 = f(x0 + h * k2[0], x1 + h * k2[1], x2 + h * k2[2], x3 + h * k2[3], u)
    k4 = f(x0 + dt * k3[0], x1 + dt * k3[1], x2 + dt * k3[2], x3 + dt * k3[3], u)
    w = dt / 6.0
    return (x0 + w * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            x1 + w * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            x2 + w * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            x3 + w * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]))


INTEGRATORS: dict[str, Callable[[Derivative, State, float, float], State]] = {
    'euler': euler_step,
    'rk4': rk4_step,
}
