"""LQG controller with an auto-regressive order-2 (AR(2)) disturbance model per mode.

Framework: the minimum-variance / LQG modal control of Kulcsar et al. 2006 (Opt. Express
14, 7464, "Optimal control, observers and integrators in adaptive optics") with AR(2)
turbulence/vibration models (Correia et al.; the paper follows Poyneer et al. 2023, who
apply LQG-AR(2) per mode).

Model, at the frame rate (Ts), per mode:

* disturbance seen by the WFS in frame k (its frame average): phi_{k+1} = a1 phi_k + a2 phi_{k-1} + w_k,
  w white with variance ``excitation_var``;
* measurement m_k = phi_k - sum_p wbar_p c_{k-p} + n_k, with the latency-weighted held
  commands of :meth:`LoopTiming.plant_weights` and white noise of variance ``noise_var``.

The full state is x_k = [phi_k, phi_{k-1}, c_{k-1}, ..., c_{k-P}]: the loop delay lives in
the command part.  Those command states are known exactly (zero covariance), so the
Kalman filter reduces to the AR(2) block driven by the pseudo-open-loop measurement
y_k = m_k + sum_p wbar_p c_{k-p}; its stationary gain comes from the discrete algebraic
Riccati equation (scipy.linalg.solve_discrete_are).

Control: the residual cost integral (d(t) - u(t))^2 dt splits exactly into one term per
held command, so by certainty equivalence the optimal c_k is the predicted mean of the
disturbance over its hold interval [(k+1) Ts + tau, (k+2) Ts + tau), approximated at the
frame level as (1 - f) phi_{k+1+j|k} + f phi_{k+2+j|k} with (j, f) = :meth:`LoopTiming.hold_split`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from wavedriver_control.controllers.base import Controller, per_mode
from wavedriver_control.model.loop_sim import LoopTiming
from wavedriver_sim.errors import InputError, require


@dataclass
class AR2Model:
    """Per-mode AR(2) coefficients and excitation variance (m^2), arrays of shape (n_modes,)."""

    a1: np.ndarray
    a2: np.ndarray
    excitation_var: np.ndarray

    def is_stationary(self) -> np.ndarray:
        """Per mode: both roots of z^2 - a1 z - a2 inside the unit circle."""
        return np.array([np.all(np.abs(np.roots([1.0, -a, -b])) < 1.0) for a, b in zip(self.a1, self.a2)])


def fit_ar2(series: np.ndarray, method: str = "yule-walker", noise_var=0.0) -> AR2Model:
    """Identify an AR(2) model per column of ``series`` (n_frames, n_modes) m.

    ``"yule-walker"`` uses the sample autocovariances r0, r1, r2; white measurement noise of
    known variance ``noise_var`` (m^2, scalar or per mode) only biases r0, so it is subtracted
    there (noise-compensated Yule-Walker).  ``"least-squares"`` regresses x_k on (x_{k-1}, x_{k-2})
    (biased by noise; use it on noiseless open-loop data).
    """
    x = np.asarray(series, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    require(x.ndim == 2 and x.shape[0] >= 10, f"series must be (n_frames >= 10, n_modes), got shape {x.shape}")
    x = x - x.mean(axis=0)
    n_modes = x.shape[1]
    nv = per_mode(noise_var, n_modes, "noise_var")
    a1, a2, q = np.empty(n_modes), np.empty(n_modes), np.empty(n_modes)
    for i in range(n_modes):
        xi = x[:, i]
        if method == "yule-walker":
            r = np.array([np.dot(xi[: len(xi) - j], xi[j:]) / len(xi) for j in range(3)])
            r0 = r[0] - nv[i]
            require(r0 > 0, f"noise_var {nv[i]:g} m^2 exceeds the series variance {r[0]:g} m^2 (mode {i})")
            a1[i], a2[i] = np.linalg.solve([[r0, r[1]], [r[1], r0]], r[1:3])
            q[i] = r0 - a1[i] * r[1] - a2[i] * r[2]
        elif method == "least-squares":
            design = np.column_stack([xi[1:-1], xi[:-2]])
            coef, *_ = np.linalg.lstsq(design, xi[2:], rcond=None)
            a1[i], a2[i] = coef
            q[i] = np.mean((xi[2:] - design @ coef) ** 2)
        else:
            raise InputError(f"method must be 'yule-walker' or 'least-squares', got {method!r}")
    require(bool(np.all(q > 0)), f"identified AR(2) excitation variance must be > 0, got {q}")
    return AR2Model(a1, a2, q)


class LQGController(Controller):
    """Per-mode LQG-AR(2) controller (see the module docstring for the model and the cost)."""

    kind = "lqg"

    def __init__(self, n_modes: int, a1, a2, excitation_var, noise_var, timing: LoopTiming = LoopTiming()):
        super().__init__(n_modes)
        self.model = AR2Model(per_mode(a1, n_modes, "a1"), per_mode(a2, n_modes, "a2"),
                              per_mode(excitation_var, n_modes, "excitation_var"))
        require(bool(np.all(self.model.excitation_var > 0)), "excitation_var must be > 0 m^2")
        require(bool(np.all(self.model.is_stationary())),
                f"AR(2) model must be stationary (roots inside the unit circle): a1={a1}, a2={a2}")
        self.noise_var = per_mode(noise_var, n_modes, "noise_var")
        require(bool(np.all(self.noise_var >= 0)), f"noise_var must be >= 0 m^2, got {noise_var}")
        self.timing = timing
        self._wbar = timing.plant_weights()
        j, frac = timing.hold_split()
        # transition matrices A (n_modes, 2, 2), Kalman gains K (n_modes, 2), prediction rows (n_modes, 2)
        self._a = np.zeros((n_modes, 2, 2))
        self._a[:, 0, 0], self._a[:, 0, 1], self._a[:, 1, 0] = self.model.a1, self.model.a2, 1.0
        self._k = np.empty((n_modes, 2))
        self._prior_cov = np.empty((n_modes, 2, 2))
        self._pred = np.empty((n_modes, 2))
        h = np.array([[1.0, 0.0]])
        for i in range(n_modes):
            # Riccati in units of the excitation variance (m^2 values ~1e-20 defeat the solver's
            # tolerances); a tiny noise floor keeps it well posed for a noiseless WFS.
            scale = self.model.excitation_var[i]
            q = np.diag([1.0, 0.0])
            r = np.array([[max(self.noise_var[i] / scale, 1e-12)]])
            p = solve_discrete_are(self._a[i].T, h.T, q, r)
            self._prior_cov[i] = p * scale
            self._k[i] = (p @ h.T / (h @ p @ h.T + r))[:, 0]
            a_pow1 = np.linalg.matrix_power(self._a[i], 1 + j)
            a_pow2 = a_pow1 @ self._a[i]
            self._pred[i] = (1.0 - frac) * a_pow1[0] + frac * a_pow2[0]
        self.reset()

    @classmethod
    def from_pseudo_open_loop(cls, pol: np.ndarray, noise_var, timing: LoopTiming = LoopTiming(),
                              method: str = "yule-walker") -> "LQGController":
        """Identify the AR(2) models from pseudo-open-loop data (n_frames, n_modes) m and build the LQG."""
        model = fit_ar2(pol, method=method, noise_var=noise_var if method == "yule-walker" else 0.0)
        return cls(model.a1.size, model.a1, model.a2, model.excitation_var, noise_var, timing)

    def reset(self):
        self._x = np.zeros((self.n_modes, 2))  # prior estimate [phi_k, phi_{k-1}] given y_0..y_{k-1}
        self._history = np.zeros((len(self._wbar), self.n_modes))  # c_{k-1}, c_{k-2}, ...

    def observe(self, measurement):
        m = self._check(measurement)
        y = m + self._wbar @ self._history  # pseudo-open-loop measurement of phi_k
        innovation = y - self._x[:, 0]
        x_post = self._x + self._k * innovation[:, None]
        command = np.einsum("mj,mj->m", self._pred, x_post)
        self._x = np.einsum("mij,mj->mi", self._a, x_post)
        self._history[1:] = self._history[:-1]
        self._history[0] = command
        return command.copy()

    @property
    def state(self):
        return {
            "a1": self.model.a1.copy(), "a2": self.model.a2.copy(),
            "excitation_var": self.model.excitation_var.copy(), "noise_var": self.noise_var.copy(),
            "kalman_gain": self._k.copy(), "prior_covariance": self._prior_cov.copy(),
            "estimate": self._x.copy(), "command_history": self._history.copy(),
        }
