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
from nmbc.muscle import _layout as layout

__all__ = ["activation_trajectory", "exponential_activation", "neural_recursion"]


def exponential_activation(u: np.ndarray | float, shape: np.ndarray | float) -> np.ndarray:
    """Activation from excitation ``u`` (dimensionless) for shape factor ``shape`` (E):
    (e^{E u} − 1) / (e^{E} − 1), u itself in the limit E → 0 (the compiled model's own
    function, element by element).

    Broadcasts ``u`` against ``shape`` (e.g. ``(n_frames, n_muscles)`` against ``(n_muscles,)``).
    """
    u_b, e_b = np.broadcast_arrays(np.asarray(u, dtype=float), np.asarray(shape, dtype=float))
    # Each element is a one-frame "muscle" of the kernel, with its own shape factor.
    out = _run_activations(
        np.zeros(1), u_b.reshape(-1, 1), {"shape_factor": e_b.reshape(-1)}, recursive=False
    )
    return out.reshape(u_b.shape)


def neural_recursion(e: np.ndarray, c1: float, c2: float) -> np.ndarray:
    """CEINMS second-order recursion of an excitation sequence ``e`` (frames along axis 0):
    u_n = α e_n − β1 u_{n−1} − β2 u_{n−2}, β1 = C1 + C2, β2 = C1 C2, α = 1 + β1 + β2, started
    at rest (u = e_0); the compiled model's recursion (with a linear activation, E = 0)."""
    if not (abs(c1) < 1 and abs(c2) < 1):
        raise ConfigError(f"c1 and c2 must lie in (-1, 1) for a stable recursion, got {c1}, {c2}")
    e = np.asarray(e, dtype=float)
    flat = e.reshape(e.shape[0], -1).T  # one "muscle" per column of e
    n = flat.shape[0]
    out = _run_activations(
        np.arange(e.shape[0], dtype=float), flat,
        {"shape_factor": np.zeros(n), "c1": np.full(n, c1), "c2": np.full(n, c2)},
        recursive=True,
    )  # fmt: skip
    return out.T.reshape(e.shape)


def _run_activations(
    time: np.ndarray, u: np.ndarray, values: dict[str, np.ndarray], recursive: bool
) -> np.ndarray:
    """The activation kernel on excitations ``u`` ``(n_muscles, n_frames)`` with the
    parameters ``values`` by name (the others 0: no delay); returns ``(n_muscles, n_frames)``."""
    u = np.ascontiguousarray(u, dtype=np.float64)
    P = np.zeros((layout.size(layout.PARAMETERS), u.shape[0]))
    for name, value in values.items():
        P[layout.row(layout.PARAMETERS, name)] = value
    out = np.empty_like(u)
    t = np.ascontiguousarray(time, dtype=np.float64)  # the layout every caller passes
    kern._activations(t, u, P, 1 if recursive else 0, out)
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
    u = np.asarray(excitation, dtype=float).T
    m = u.shape[0]
    values = {
        "shape_factor": shape,
        "c1": -0.5 if c1 is None else c1,
        "c2": -0.5 if c2 is None else c2,
        "delay": 0.0 if delay is None else delay,
    }
    return _run_activations(
        time,
        u,
        {k: np.broadcast_to(np.asarray(v, dtype=float), (m,)) for k, v in values.items()},
        recursive,
    ).T
