"""Wind at the vehicle: mean wind, Dryden turbulence (MIL-F-8785C low altitude) and 1-cosine gusts.

Dryden (MIL-F-8785C section 3.7, MIL-HDBK-1797 appendix A, low-altitude form, h in ft, 10 <= h <= 1000):

    L_w = h,  L_u = L_v = h / (0.177 + 0.000823 h)^1.2
    sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    Phi_u(w) = sigma_u^2 (2 L_u / (pi V)) / (1 + (L_u w / V)^2)
    Phi_v(w) = sigma_v^2 (L_v / (pi V)) (1 + 3 (L_v w / V)^2) / (1 + (L_v w / V)^2)^2   (Phi_w likewise)

one-sided in w [rad/s] (the integral over w in [0, inf) is sigma^2), with V the mean airspeed: for a
hovering vehicle, the mean wind speed (Taylor's frozen turbulence). u is along the mean wind, v across it
in the horizontal plane, w vertical. The forming filters H_u = sigma_u sqrt(2 L_u/(pi V)) / (1 + T_u s),
H_v = sigma_v sqrt(L_v/(pi V)) (1 + sqrt(3) T_v s) / (1 + T_v s)^2 (T = L / V) are driven by white noise of
unit one-sided PSD, i.e. a Wiener process of intensity pi (E[n(t) n(s)] = pi delta(t - s)).

Discretisation: exact (the sampled process has exactly the continuous process's statistics at the
sample instants). Each filter is written as dx = A x dt + B dW; over dt, x_{k+1} = Ad x_k + e_k with
Ad = expm(A dt) and e_k ~ N(0, Qd), Qd = pi * integral_0^dt expm(A s) B B^T expm(A^T s) ds (Van Loan's
matrix exponential). The output y = C x has no direct term (each filter has relative degree one), so
no dt-dependent white-noise scaling enters anywhere. The initial state is drawn from the stationary
covariance, so the turbulence is stationary from t = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

from .streams import stream

FT = 0.3048  # m
KNOT = 0.514444  # m/s
#: MIL-F-8785C W20 (wind speed at 20 ft) per turbulence level [m/s]: light 15 kt, moderate 30 kt, severe 45 kt.
W20_BY_INTENSITY = {"light": 15 * KNOT, "moderate": 30 * KNOT, "severe": 45 * KNOT}
WHITE_NOISE_INTENSITY = math.pi  # unit one-sided PSD in rad/s <=> Wiener intensity pi


@dataclass(frozen=True)
class DrydenParameters:
    """Scale lengths [m] and intensities [m/s] of the three components, and the mean airspeed V [m/s]."""

    length_u: float
    length_v: float
    length_w: float
    sigma_u: float
    sigma_v: float
    sigma_w: float
    airspeed: float

    @classmethod
    def low_altitude(cls, altitude: float, w20: float, airspeed: float) -> "DrydenParameters":
        """MIL-F-8785C low-altitude values at ``altitude`` [m] (clamped to 10..1000 ft), W20 [m/s], V [m/s]."""
        for name, value in (("altitude", altitude), ("w20", w20), ("airspeed", airspeed)):
            if not np.isfinite(value):
                raise ValueError(f"Dryden {name} must be finite, got {value!r}")
        if airspeed <= 0:
            raise ValueError(f"Dryden airspeed (the mean wind speed when hovering) must be > 0 m/s, got {airspeed!r}")
        if w20 < 0:
            raise ValueError(f"Dryden w20 must be >= 0 m/s, got {w20!r}")
        h = min(max(altitude / FT, 10.0), 1000.0)  # ft
        factor = 0.177 + 0.000823 * h
        length_w = h * FT
        length_uv = h / factor ** 1.2 * FT
        sigma_w = 0.1 * w20
        sigma_uv = sigma_w / factor ** 0.4
        return cls(length_uv, length_uv, length_w, sigma_uv, sigma_uv, sigma_w, float(airspeed))

    def psd(self, component: str, omega) -> np.ndarray:
        """Analytic one-sided PSD [(m/s)^2 / (rad/s)] of ``component`` in u, v, w at ``omega`` [rad/s]."""
        length, sigma = self._component(component)
        x = (length * np.asarray(omega, dtype=float) / self.airspeed) ** 2
        if component == "u":
            return sigma ** 2 * 2 * length / (math.pi * self.airspeed) / (1 + x)
        return sigma ** 2 * length / (math.pi * self.airspeed) * (1 + 3 * x) / (1 + x) ** 2

    def _component(self, component: str) -> tuple[float, float]:
        table = {"u": (self.length_u, self.sigma_u), "v": (self.length_v, self.sigma_v),
                 "w": (self.length_w, self.sigma_w)}
        if component not in table:
            raise ValueError(f"Dryden component must be one of u, v, w, got {component!r}")
        return table[component]

    def state_space(self, component: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C) of the forming filter (input: unit one-sided-PSD white noise)."""
        length, sigma = self._component(component)
        T = length / self.airspeed
        if sigma == 0.0:
            return np.array([[-1.0 / T]]), np.zeros((1, 1)), np.zeros((1, 1))
        if component == "u":
            gain = sigma * math.sqrt(2 * length / (math.pi * self.airspeed))
            return np.array([[-1.0 / T]]), np.array([[1.0]]), np.array([[gain / T]])
        gain = sigma * math.sqrt(length / (math.pi * self.airspeed))
        # (1 + sqrt3 T s) / (1 + T s)^2 in controllable canonical form
        A = np.array([[0.0, 1.0], [-1.0 / T ** 2, -2.0 / T]])
        B = np.array([[0.0], [1.0]])
        C = gain * np.array([[1.0 / T ** 2, math.sqrt(3.0) / T]])
        return A, B, C


def exact_discretisation(A: np.ndarray, B: np.ndarray, dt: float, intensity: float = WHITE_NOISE_INTENSITY):
    """(Ad, Qd) of dx = A x dt + B dW, E[dW dW^T] = intensity dt, over dt (Van Loan 1978)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = intensity * B @ B.T
    M[n:, n:] = A.T
    E = expm(M * dt)
    Ad = E[n:, n:].T
    Qd = Ad @ E[:n, n:]
    return Ad, 0.5 * (Qd + Qd.T)


class DrydenTurbulence:
    """Three-axis Dryden turbulence sampled every ``dt`` [s], in world ENU, along ``heading`` [rad] (the mean
    wind's direction of travel, from +x towards +y). ``rng``: its own generator."""

    def __init__(self, parameters: DrydenParameters, dt: float, heading: float, rng: np.random.Generator):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"turbulence dt must be a positive number of seconds, got {dt!r}")
        self.parameters, self.dt = parameters, float(dt)
        blocks = [parameters.state_space(c) for c in "uvw"]
        sizes = [a.shape[0] for a, _, _ in blocks]
        n = sum(sizes)
        self._Ad, self._C = np.zeros((n, n)), np.zeros((3, n))
        Qd, P = np.zeros((n, n)), np.zeros((n, n))
        start = 0
        for axis, ((A, B, C), size) in enumerate(zip(blocks, sizes)):
            s = slice(start, start + size)
            Ad, Q = exact_discretisation(A, B, self.dt)
            self._Ad[s, s], Qd[s, s], self._C[axis, s] = Ad, Q, C
            P[s, s] = solve_continuous_lyapunov(A, -WHITE_NOISE_INTENSITY * B @ B.T)
            start += size
        self._L = _cholesky_psd(Qd)
        c, s = math.cos(heading), math.sin(heading)
        self._to_world = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self._rng = rng
        self._x = _cholesky_psd(P) @ rng.standard_normal(n)

    def step(self) -> np.ndarray:
        """The turbulence velocity now [m/s, world], then advance one dt."""
        out = self._to_world @ (self._C @ self._x)
        self._x = self._Ad @ self._x + self._L @ self._rng.standard_normal(self._x.size)
        return out

    def sample(self, n: int) -> np.ndarray:
        """(n, 3) consecutive samples in the (u, v, w) frame (for spectra)."""
        out = np.empty((n, 3))
        noise = self._rng.standard_normal((n, self._x.size))
        x, Ad, L, C = self._x, self._Ad, self._L, self._C
        for k in range(n):
            out[k] = C @ x
            x = Ad @ x + L @ noise[k]
        self._x = x
        return out


def _cholesky_psd(Q: np.ndarray) -> np.ndarray:
    """A factor L with L L^T = Q for a positive semi-definite Q (zero blocks allowed)."""
    w, V = np.linalg.eigh(0.5 * (Q + Q.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


@dataclass(frozen=True)
class Gust:
    """A discrete 1-cosine gust (MIL-F-8785C 3.7.4) met by a hovering vehicle.

    ``start`` [s]; ``amplitude`` [m/s, world ENU] (V_m along each axis); ``rise_time`` [s]: d_m / V, the time
    the gust front takes to build up; ``hold`` [s]: time at V_m before it falls back by the mirrored
    1-cosine (``inf``: the standard's step-like form, V_m beyond d_m).
    """

    start: float
    amplitude: tuple[float, float, float]
    rise_time: float
    hold: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.rise_time) and self.rise_time > 0):
            raise ValueError(f"gust rise_time must be > 0 s, got {self.rise_time!r}")
        if not (self.hold >= 0):
            raise ValueError(f"gust hold must be >= 0 s, got {self.hold!r}")
        if len(self.amplitude) != 3 or not np.all(np.isfinite(self.amplitude)):
            raise ValueError(f"gust amplitude must be 3 finite m/s values, got {self.amplitude!r}")

    def velocity(self, t: float) -> np.ndarray:
        tau = t - self.start
        fall = tau - self.rise_time - self.hold
        if tau <= 0:
            shape = 0.0
        elif tau < self.rise_time:
            shape = 0.5 * (1 - math.cos(math.pi * tau / self.rise_time))
        elif fall <= 0:
            shape = 1.0
        elif fall < self.rise_time:
            shape = 0.5 * (1 + math.cos(math.pi * fall / self.rise_time))
        else:
            shape = 0.0
        return shape * np.asarray(self.amplitude, dtype=float)


@dataclass(frozen=True)
class WindSettings:
    """The ``[wind]`` table: mean wind [m/s, world], Dryden on/off with W20 [m/s] and altitude [m], gusts."""

    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence: bool = False
    w20: float = 0.0
    altitude: float = 2.0
    gusts: tuple[Gust, ...] = field(default_factory=tuple)

    @property
    def active(self) -> bool:
        return bool(self.turbulence or self.gusts or np.any(np.asarray(self.mean) != 0))


class WindField:
    """Wind velocity at the vehicle, world ENU [m/s], on the control grid: mean + Dryden + gusts."""

    def __init__(self, settings: WindSettings, dt: float, seed: int):
        self.settings = settings
        mean = np.asarray(settings.mean, dtype=float)
        self._mean = mean
        self._turbulence = None
        if settings.turbulence:
            speed = float(np.linalg.norm(mean[0:2]))
            if speed <= 0:
                raise ValueError("[wind] turbulence needs a horizontal mean wind (Dryden's V is the mean wind speed)")
            parameters = DrydenParameters.low_altitude(settings.altitude, settings.w20, speed)
            self._turbulence = DrydenTurbulence(parameters, dt, math.atan2(mean[1], mean[0]), stream(seed, "wind"))
        self._next_t = 0.0
        self.dt = dt

    def velocity(self, t: float) -> np.ndarray:
        """Wind at time ``t``; call once per control step, in order (the turbulence is a sampled process)."""
        wind = self._mean.copy()
        if self._turbulence is not None:
            wind += self._turbulence.step()
        for gust in self.settings.gusts:
            wind += gust.velocity(t)
        return wind
