"""Muscle activation from excitation (Appendix A), with CEINMS's optional neural dynamics.

``a = (e^{E u} − 1)/(e^{E} − 1)`` with shape factor ``E`` (``E → 0`` gives ``a = u``; computed
with ``expm1`` so that small ``E`` loses no precision and ``E = 0`` does not divide by zero).

Optionally, as in CEINMS (Lloyd & Besier 2003), the excitation first passes an electromechanical
delay ``d`` and a critically damped second-order recursion per frame::

    u_n = α e(t_n − d) − β1 u_{n−1} − β2 u_{n−2},  β1 = C1 + C2, β2 = C1 C2, α = 1 + β1 + β2

(unity gain; poles at −C1 and −C2, stable for |C1|, |C2| < 1). C1 and C2 are per-frame
coefficients, so their time constants scale with the frame rate. CEINMS-RT applies only the
exponential at run time.
"""

from __future__ import annotations

import numpy as np

from nmbc.errors import ConfigError
from nmbc.muscle import _kernels as kern

__all__ = ["activation_trajectory", "exponential_activation", "neural_recursion"]


def exponential_activation(u: np.ndarray | float, shape: np.ndarray | float) -> np.ndarray:
    """Activation from excitation ``u`` (dimensionless) for shape factor ``shape`` (E).

    Broadcasts ``u`` against ``shape`` (e.g. ``(n_frames, n_muscles)`` against ``(n_muscles,)``).
    """
    u = np.asarray(u, dtype=float)
    e = np.asarray(shape, dtype=float)
    small = np.abs(e) < 1e-10
    safe = np.where(small, 1.0, e)
    exact = np.expm1(safe * u) / np.expm1(safe)
    return np.where(small, u * (1.0 + 0.5 * e * (u - 1.0)), exact)


def neural_recursion(e: np.ndarray, c1: float, c2: float) -> np.ndarray:
    """CEINMS second-order recursion of an excitation sequence ``e`` (frames along axis 0)."""
    if not (abs(c1) < 1 and abs(c2) < 1):
        raise ConfigError(f"c1 and c2 must lie in (-1, 1) for a stable recursion, got {c1}, {c2}")
    e = np.asarray(e, dtype=float)
    b1, b2 = c1 + c2, c1 * c2
    alpha = 1.0 + b1 + b2
    out = np.empty_like(e)
    u1 = u2 = e[0]
    for i in range(e.shape[0]):
        un = alpha * e[i] - b1 * u1 - b2 * u2
        out[i] = un
        u2, u1 = u1, un
    return out


def activation_trajectory(
    time: np.ndarray,
    excitation: np.ndarray,
    shape: np.ndarray,
    c1: np.ndarray | None = None,
    c2: np.ndarray | None = None,
    delay: np.ndarray | None = None,
    recursive: bool = False,
) -> np.ndarray:
    """Activations of several muscles over a trial (compiled kernel).

    Parameters
    ----------
    time
        Frame times, s, shape ``(n_frames,)``, strictly increasing.
    excitation
        Shape ``(n_frames, n_muscles)``.
    shape, c1, c2, delay
        Per muscle, shape ``(n_muscles,)``; delay in s (applied by linear interpolation in time,
        the first excitation held before the trial starts).
    recursive
        Apply the second-order recursion before the exponential.

    Returns
    -------
    numpy.ndarray
        Activations, shape ``(n_frames, n_muscles)``.
    """
    u = np.ascontiguousarray(np.asarray(excitation, dtype=float).T)
    m = u.shape[0]
    P = np.zeros((kern.N_PARAMS, m))
    P[kern.P_SHAPE] = shape
    P[kern.P_C1] = -0.5 if c1 is None else c1
    P[kern.P_C2] = -0.5 if c2 is None else c2
    P[kern.P_DELAY] = 0.0 if delay is None else delay
    out = np.empty_like(u)
    t = np.ascontiguousarray(time, dtype=np.float64)  # the layout every caller passes
    kern._activations(t, u, P, 1 if recursive else 0, out)
    return out.T
