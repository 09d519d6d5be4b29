"""Constant-acceleration relative-motion model of the paper.

.. math::

    X_{k+1} = \\Phi X_k + G c_k + w_k,\\quad z_k = H X_k + v_k

with X = [r, u, a]^T (m, m/s, m/s^2), an optional known acceleration input
c_k (m/s^2) entering through G = [T^2/2, T, 0]^T, w ~ N(0, Q), v ~ N(0, R).
"""

from __future__ import annotations

import numpy as np

__all__ = ["transition", "input_matrix", "H", "q_paper", "q_white_jerk", "singer", "singer_input", "PAPER_Q_DIAG"]

H = np.array([[1.0, 0.0, 0.0]])
PAPER_Q_DIAG = (0.1, 0.5, 0.2)


def transition(T: float) -> np.ndarray:
    """State transition matrix Phi(T) of the constant-acceleration model (T in s)."""
    return np.array([[1.0, T, 0.5 * T * T], [0.0, 1.0, T], [0.0, 0.0, 1.0]])


def input_matrix(T: float) -> np.ndarray:
    """Input matrix G(T) of a known acceleration held over one period."""
    return np.array([0.5 * T * T, T, 0.0])


def q_paper(diag: tuple[float, float, float] = PAPER_Q_DIAG) -> np.ndarray:
    """The paper's diagonal process noise Q = diag(0.1, 0.5, 0.2) per step."""
    return np.diag(np.asarray(diag, dtype=float))


def q_white_jerk(q: float, T: float) -> np.ndarray:
    """Discretized continuous white-noise-jerk process noise.

    .. math::

        Q = q \\begin{bmatrix} T^5/20 & T^4/8 & T^3/6 \\\\
                               T^4/8 & T^3/3 & T^2/2 \\\\
                               T^3/6 & T^2/2 & T \\end{bmatrix}

    Parameters
    ----------
    q : float
        Jerk power spectral density, m^2/s^5.
    T : float
        Sampling period, s.
    """
    return q * np.array(
        [
            [T**5 / 20, T**4 / 8, T**3 / 6],
            [T**4 / 8, T**3 / 3, T**2 / 2],
            [T**3 / 6, T**2 / 2, T],
        ]
    )


def singer(tau_u: float, tau_a: float, q: float, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean-reverting (Singer-type) relative-motion model: Phi and Q over one period.

    .. math::

        \\dot r = u,\\quad \\dot u = -u/\\tau_u + a,\\quad \\dot a = -a/\\tau_a + w,
        \\quad E[w(t) w(s)] = q\\,\\delta(t - s)

    The relative speed relaxes towards 0 (the formation holds station) and the
    relative acceleration towards 0 (maneuvers end); with both time constants
    infinite it is the constant-acceleration model with white-noise jerk
    (:func:`q_white_jerk`). Discretized exactly with Van Loan's method:
    ``expm([[-A, G q G'], [0, A']] T)`` gives Phi = expm(A T) and
    Q = Phi * (upper-right block).

    Parameters
    ----------
    tau_u, tau_a : float
        Time constants of u and a, s.
    q : float
        Jerk power spectral density, m^2/s^5.
    T : float
        Sampling period, s.
    """
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0, 0.0], [0.0, -1.0 / tau_u, 1.0], [0.0, 0.0, -1.0 / tau_a]])
    GqG = np.zeros((3, 3))
    GqG[2, 2] = q
    M = np.zeros((6, 6))
    M[:3, :3], M[:3, 3:], M[3:, 3:] = -A, GqG, A.T
    E = expm(M * T)
    Phi = E[3:, 3:].T
    Q = Phi @ E[:3, 3:]
    return Phi, 0.5 * (Q + Q.T)


def singer_input(tau_u: float, tau_a: float, T: float) -> np.ndarray:
    """Input vector Gamma of the mean-reverting model for a known acceleration c held over one period.

    .. math::

        \\dot u = -u/\\tau_u + a + c,\\quad \\Gamma = \\int_0^T e^{A s}\\,ds\\;[0, 1, 0]^T

    (the upper-right block of ``expm([[A, B], [0, 0]] T)``). With tau_u infinite it is
    :func:`input_matrix`, [T^2/2, T, 0]. c enters the speed, not the mean-reverting acceleration
    state: it is the wingman's own acceleration (``filter.range_own_input``), known, while the
    state holds the leader's.
    """
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0, 0.0], [0.0, -1.0 / tau_u, 1.0], [0.0, 0.0, -1.0 / tau_a]])
    M = np.zeros((4, 4))
    M[:3, :3], M[1, 3] = A, 1.0
    g = expm(M * T)[:3, 3]
    return np.array([g[0], g[1], 0.0])
