"""Estimate of the parameters the NMPC's prediction scales its applied forces and moments by.

A drawn vehicle's thrust-gain error and centre-of-mass offset give a force error g F and a moment error
g M - r x F that turn with the nozzle forces F (on ``circle_limit`` at 2.8 rad/s): a constant force or moment
estimate follows such a rotation with a residual of about half its size (docs/nmpc.md). This estimator fits
theta = (thrust-gain error g [1], CoM offset r [m, body]) to the one-step prediction errors the NMPC's
disturbance estimate already computes, by recursive least squares::

    e = Phi(z) (theta - theta_hat) + noise,   e = (m dv / dt (world), J dw / dt (body))

with Phi the prediction's own sensitivity of (m v', J w') to theta (``NmpcOcp.adaptation_sensitivity``).

- Forgetting ``forgetting`` per update (memory ``1 / (1 - forgetting)`` periods), the covariance capped at the
  prior's diagonal so that it cannot wind up.
- The fit is on Phi minus its running mean (time constant ``excitation_time``): the mean part of Phi theta is a
  constant force and moment, the constant estimates' job; they give back the mean part of each step of theta
  (:meth:`ActuationEstimator.step`), so adapting theta moves only the varying part of the prediction.
- Frozen (no update, no forgetting) unless the body force has moved from its running mean by at least
  ``excitation`` of the weight: at hover Phi is constant and theta is the same as a constant force and moment;
  a gust in locked flight tilts the body, not the body force, so it does not excite either.
- Bounded: |g| <= ``gain_bound``, |r_i| <= ``offset_bound``.

One gain for all four fans: a differential gain is not observable apart from r in level flight (in roll and
pitch it is a constant moment, in yaw it has the pattern of an in-plane CoM offset; docs/nmpc.md).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

N_THETA = 4  #: thrust-gain error, then the CoM offset (3)


@dataclass(frozen=True)
class AdaptationSettings:
    """The estimator's tuning; units in brackets."""

    forgetting: float = 0.995  #: per update: a memory of 200 periods (4 s at 50 Hz) [1]
    force_noise: float = 0.3  #: 1-sigma of the force prediction error m dv / dt [N]
    moment_noise: float = 0.01  #: 1-sigma of the moment prediction error J dw / dt [N m]
    gain_prior: float = 0.05  #: prior 1-sigma of the thrust-gain error (lab draws 3 % + 3 % per fan) [1]
    offset_prior: float = 0.005  #: prior 1-sigma of each CoM offset component (lab: 2-3 mm) [m]
    gain_bound: float = 0.2  #: [1]
    offset_bound: float = 0.02  #: [m]
    excitation: float = 0.15  #: body force change from its running mean that lets it learn [fraction of m g]
    excitation_time: float = 1.0  #: time constant of that running mean [s]

    def __post_init__(self):
        for name, value in asdict(self).items():
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise ValueError(f"AdaptationSettings.{name} must be a positive number, got {value!r}")
        if not self.forgetting <= 1.0:
            raise ValueError(f"AdaptationSettings.forgetting must be in (0, 1], got {self.forgetting!r}")


class ActuationEstimator:
    """Recursive least squares of (thrust-gain error, CoM offset) from the NMPC's prediction errors."""

    def __init__(self, settings: AdaptationSettings | None = None):
        self.settings = settings if settings is not None else AdaptationSettings()
        s = self.settings
        self._prior = np.array([s.gain_prior] + [s.offset_prior] * 3) ** 2
        self._bound = np.array([s.gain_bound] + [s.offset_bound] * 3)
        self._weight = 1.0 / np.array([s.force_noise] * 3 + [s.moment_noise] * 3)  # rows scaled to unit noise
        self.reset()

    def reset(self) -> None:
        self.theta = np.zeros(N_THETA)  #: thrust-gain error [1], CoM offset [m, body]
        self.covariance = np.diag(self._prior)
        self.updates = 0  #: updates made (excited periods)
        self._mean_force: np.ndarray | None = None  # running means of the body force and the sensitivity
        self._mean_sensitivity: np.ndarray | None = None
        self._mean_disturbance: np.ndarray | None = None

    @property
    def gain_error(self) -> float:
        return float(self.theta[0])

    @property
    def com_offset(self) -> np.ndarray:
        return self.theta[1:4].copy()

    def step(self, sensitivity: np.ndarray, error: np.ndarray, constants: np.ndarray, body_force: np.ndarray,
             dt: float, weight: float) -> tuple[np.ndarray, np.ndarray]:
        """One period: the prediction error (6), its sensitivity to theta (6 x 4), the constant force and moment
        estimates the prediction used (6), the body force [N] (3), the period [s] and the weight [N]. Returns
        (explained, transfer), each (6): the change of the prediction error's varying part this step explains,
        and the mean sensitivity times the step of theta, which the constant estimates give back so that the
        mean prediction does not move.

        The regression is of the whole disturbance the prediction lacked, D = error + constants + Phi theta_hat
        (what the nominal model misses), on Phi, both minus their running means: D - mean D = (Phi - mean Phi)
        theta + noise whatever the constant part and however the constant estimates follow it. (Fitting the
        error itself made the two fight: on a 2 m/s circle the constant force estimate follows a third of the
        turning error, and the gain estimate stalled at a fifth of the truth after 3 s.)"""
        sensitivity = np.asarray(sensitivity, dtype=float)
        force = np.asarray(body_force, dtype=float)
        if sensitivity.shape != (6, N_THETA) or force.shape != (3,) or not np.all(np.isfinite(sensitivity)):
            raise ValueError(f"sensitivity must be finite (6, {N_THETA}) and body_force (3,), got "
                             f"{sensitivity.shape} and {force.shape}")
        disturbance = np.asarray(error, dtype=float) + np.asarray(constants, dtype=float) + sensitivity @ self.theta
        if self._mean_force is None:
            self._mean_force, self._mean_sensitivity = force.copy(), sensitivity.copy()
            self._mean_disturbance = disturbance.copy()
        excited = np.linalg.norm(force - self._mean_force) >= self.settings.excitation * weight
        varying, target = sensitivity - self._mean_sensitivity, disturbance - self._mean_disturbance
        mean = self._mean_sensitivity.copy()
        rate = min(dt / self.settings.excitation_time, 1.0)
        self._mean_force += rate * (force - self._mean_force)
        self._mean_sensitivity += rate * varying
        self._mean_disturbance += rate * target
        if not excited:
            return np.zeros(6), np.zeros(6)
        step = self.update(varying, target - varying @ self.theta)
        return varying @ step, mean @ step

    def update(self, regressor: np.ndarray, error: np.ndarray) -> np.ndarray:
        """One RLS step on the prediction error (6) with its regressor (6 x 4); returns the step of theta (after
        the bounds)."""
        phi = np.asarray(regressor, dtype=float) * self._weight[:, None]
        e = np.asarray(error, dtype=float) * self._weight
        if phi.shape != (6, N_THETA) or e.shape != (6,) or not (np.all(np.isfinite(phi)) and np.all(np.isfinite(e))):
            raise ValueError(f"regressor must be finite (6, {N_THETA}) and error finite (6,), got "
                             f"{np.shape(regressor)} and {np.shape(error)}")
        P = self.covariance / self.settings.forgetting
        scale = np.sqrt(np.maximum(1.0, np.diag(P) / self._prior))  # capped at the prior: no wind-up
        P = P / np.outer(scale, scale)
        gain = np.linalg.solve(phi @ P @ phi.T + np.eye(6), phi @ P).T  # P phi^T S^-1
        old = self.theta
        self.theta = np.clip(old + gain @ e, -self._bound, self._bound)
        P = P - gain @ phi @ P
        self.covariance = 0.5 * (P + P.T)
        self.updates += 1
        return self.theta - old
