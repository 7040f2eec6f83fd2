"""One flight's conditions at run time: the object the closed loop calls (``simulation.simulate``).

``FlightConditions`` is built from a preset (plus a scenario's own tables) and a seed. It gives the plant model
and parameters (the drawn vehicle), turns the true state into what the controller reads (:meth:`observe`:
IMU + pose sources through the EKF, or the true state under ``ideal``), and carries a command to the plant
(:meth:`advance`: wind at t, compute delay, servo frames, fan gains). Under ``ideal`` every method is the
identity of today's loop, so the flight is bit for bit the same. One object per flight; not thread-safe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..dynamics import STATE, FlexbeeModel
from ..params import FlexbeeParams
from ..rotations import quat_multiply_floats, quat_relative_floats, rotation_rows_floats
from ..rotations import quat_multiply_np as quat_multiply
from .estimator import ErrorStateEkf, rotation_log_floats
from .latency import ActuatorPipeline
from .presets import DEFAULT_CONDITIONS, load_conditions
from .sensors import AidingSensor, Imu, Measurement, small_rotation, small_rotation_floats
from .settings import ConditionsSettings
from .streams import check_seed, stream
from .uncertainty import draw_vehicle
from .wind import WindField

NEES_PROBABILITY = 0.95
NEES_BATCH = 50  # steps whose NEES is computed in one stacked solve


@dataclass(frozen=True)
class ConditionsLog:
    """Per control step: what the controller read (13: position, velocity, quaternion, rate), the wind at the
    vehicle [m/s, world], and (with an estimator) the 15-state error and its NEES."""

    estimate: np.ndarray
    wind: np.ndarray
    error: np.ndarray | None
    nees: np.ndarray | None

    def summary(self) -> dict:
        """Estimate error RMS (position [m], velocity [m/s], attitude [rad]) and the NEES inside its bounds."""
        if self.error is None:
            return {}
        from scipy.stats import chi2  # here, not at import: scipy.stats costs about a second of every start

        low, high = chi2.ppf([(1 - NEES_PROBABILITY) / 2, (1 + NEES_PROBABILITY) / 2], self.error.shape[1])
        rms = lambda block: float(np.sqrt(np.mean(np.sum(self.error[:, block] ** 2, axis=1))))
        return {"estimate_rms_position_m": rms(slice(0, 3)), "estimate_rms_velocity_m_s": rms(slice(3, 6)),
                "estimate_rms_attitude_rad": rms(slice(6, 9)),
                "nees_fraction_in_95_bounds": float(np.mean((self.nees >= low) & (self.nees <= high)))}


class FlightConditions:
    """The conditions of one flight (see the module docstring)."""

    def __init__(self, settings: ConditionsSettings, params: FlexbeeParams, dt: float, seed: int = 0, *,
                 compiled: bool | None = None):
        self.settings, self.params, self.dt, self.seed = settings, params, float(dt), check_seed(seed)
        self.vehicle = draw_vehicle(settings.uncertainty, params, stream(seed, "vehicle"))
        self._wind = WindField(settings.wind, dt, seed) if settings.wind.active else None
        self._imu = Imu(settings.imu, stream(seed, "sensor:imu")) if settings.estimated else None
        self._aiding = [AidingSensor(name, spec, stream(seed, f"sensor:{name}"))
                        for name, spec in settings.aiding.items()]
        self._ekf = (ErrorStateEkf(settings.estimator_settings(params.gravity), compiled=compiled)
                     if settings.estimated else None)
        self._pipeline = None
        self._base_parameters: np.ndarray | None = None  # set by plant_parameters
        self._wind_set = self._parameters_set = None  # the wind (bytes) and p last handed to the plant (advance)
        self._rows: list[tuple] = []

    @classmethod
    def for_scenario(cls, conditions: str | ConditionsSettings, scenario, params: FlexbeeParams,
                     seed: int = 0, *, compiled: bool | None = None) -> "FlightConditions":
        """The preset ``conditions`` with ``scenario``'s own condition tables (if it has any) on top; ``compiled``:
        the estimator's kernels (:class:`~flexbee_opt.conditions.estimator.ErrorStateEkf`)."""
        tables = getattr(scenario, "conditions_tables", None) or {}
        return cls(load_conditions(conditions, tables), params, scenario.control_period, seed, compiled=compiled)

    @property
    def name(self) -> str:
        return self.settings.name

    # -- plant -----------------------------------------------------------------------------------
    @property
    def command_delay(self) -> float:
        """How long after the state it reads a command acts [s], when that is known in advance: the compute
        delay (0 when the delay is the controller's measured solve time, known only after the solve)."""
        latency = self.settings.latency
        return 0.0 if latency.measured_solve_time else float(latency.compute_delay)

    def plant_model(self, scenario) -> FlexbeeModel:
        """The plant of ``scenario``: its own model under ``ideal``, else the drawn vehicle with the conditions
        terms, with the scenario's contact with the world if it has one (a perch's pipe)."""
        if self.settings.ideal:
            return scenario.plant_model(self.params)
        return self.model_for(scenario.plant.thrust_lag, scenario.plant.servo_dynamics,
                              getattr(scenario.plant, "contact", None))

    def model_for(self, thrust_lag: bool = True, servo_dynamics: bool = True, contact=None) -> FlexbeeModel:
        """The plant model for a loop without a :class:`~flexbee_opt.scenarios.Scenario` (e.g. the perch)."""
        params = self.params if self.settings.ideal else self.vehicle.params
        drawn = not self.settings.ideal  # the arm a parameter: one expression (one compiled plant) for every draw
        return FlexbeeModel(params, inputs="commands", thrust_lag=thrust_lag, servo_dynamics=servo_dynamics,
                            contact=contact, flight_conditions=drawn, arm_parameter=drawn)

    def plant_parameters(self, scenario, model: FlexbeeModel) -> np.ndarray:
        """The plant's p: the drawn vehicle times the scenario's mismatch scales, its wind force, drag, CoM, fans."""
        if self.settings.ideal and not model.flight_conditions:
            return scenario.plant_parameters(model)
        return self.parameters_for(model, scenario.disturbance)

    def parameters_for(self, model: FlexbeeModel, disturbance=None) -> np.ndarray:
        """p of ``model`` for the drawn vehicle and an optional ``disturbance`` (mass/inertia scales, wind force)."""
        mass_scale = disturbance.mass_scale if disturbance is not None else 1.0
        inertia_scale = disturbance.inertia_scale if disturbance is not None else 1.0
        wind_force = disturbance.wind_force if disturbance is not None else (0.0, 0.0, 0.0)
        v = self.vehicle
        p = model.default_parameters(mass=v.mass * mass_scale, inertia=np.asarray(v.inertia) * inertia_scale,
                                     wind=wind_force)
        c = model.conditions
        if c is not None:
            p[c.drag_quadratic], p[c.drag_linear] = self.settings.drag.quadratic, self.settings.drag.linear
            p[c.com_offset], p[c.fan_time_constants] = v.com_offset, v.fan_time_constants
            self._base_parameters = p.copy()
        return p

    # -- loop ------------------------------------------------------------------------------------
    def reset(self, x0: np.ndarray, initial_command: np.ndarray, t0: float = 0.0) -> np.ndarray:
        """Start the flight at the true state ``x0``; returns what the controller reads at ``t0``."""
        self._rows = []
        self._nees_pending: list[tuple[int, np.ndarray, np.ndarray]] = []  # (row, covariance, error)
        self._previous = None
        self._pending: list[Measurement] = []
        if not self.settings.latency.ideal or np.any(self.vehicle.thrust_gains != 1.0) or self.settings.fan_faults:
            self._pipeline = ActuatorPipeline(self.settings.latency, self.params, initial_command,
                                              self.vehicle.thrust_gains, self.settings.fan_faults)
        if self._ekf is not None:
            # the filter starts from the truth off by a draw of its own initial covariance
            rng = stream(self.seed, "estimator")
            sigma = np.sqrt(np.diag(self._ekf.settings.initial_covariance()))
            self._ekf.reset(t0, x0[0:3] + sigma[0:3] * rng.standard_normal(3),
                            x0[3:6] + sigma[3:6] * rng.standard_normal(3),
                            quat_multiply(x0[6:10], small_rotation(sigma[6:9] * rng.standard_normal(3))))
        return np.asarray(x0[0:13], dtype=float).copy()

    def observe(self, t: float, x: np.ndarray) -> np.ndarray:
        """What the controller reads at ``t`` given the true state ``x`` (call once per step, in order)."""
        x = np.asarray(x, dtype=float)
        wind = self._wind_at(t)
        if self._ekf is None:
            seen = x[STATE.rigid_body].copy()
            self._rows.append((seen, wind, None, None))
            return x.copy()
        ekf, imu = self._ekf, self._imu
        state = x[STATE.rigid_body].tolist()  # the true state as Python floats, read below without NumPy calls
        if self._previous is not None:
            gyro, accel = imu.measure(*self._imu_truth(self._previous, state, self.dt), self.dt)
            ekf.predict(gyro, accel, self.dt)
        self._previous = state
        yaw = math.atan2(2 * (state[6] * state[9] + state[7] * state[8]), 1 - 2 * (state[8] ** 2 + state[9] ** 2))
        for sensor in self._aiding:
            measurement = sensor.sample(t, state[0:3], state[6:10], yaw)
            if measurement is not None:
                self._pending.append(measurement)
        arrived = [m for m in self._pending if m.arrival <= t + 1e-9]
        self._pending = [m for m in self._pending if m.arrival > t + 1e-9]
        ekf.fuse(arrived)
        truth = (state[0:3], state[3:6], state[6:10], imu.gyro_bias, imu.accel_bias)
        seen = ekf.estimate_vector()
        error = ekf.error(*truth)
        # the NEES is only logged: computed in batches (one LAPACK call for many steps, the same numbers)
        self._nees_pending.append((len(self._rows), ekf.covariance, error))
        self._rows.append([seen, wind, error, None])
        if len(self._nees_pending) >= NEES_BATCH:
            self._flush_nees()
        out = x.copy()
        out[0:13] = seen  # actuator states, if any, stay true: the controller's model does not read them
        return out

    def _imu_truth(self, previous, x, dt: float) -> tuple[list, np.ndarray]:
        """The mean body rate and specific force over the last period: the exact rotation increment over dt,
        and the velocity increment seen through the mid-period attitude (what a delta-angle / delta-velocity
        IMU integrates, in the form the EKF's prediction uses). ``previous`` and ``x``: the rigid-body states
        (13) as lists of Python floats; the array form's operations, NumPy only for the BLAS product."""
        q0 = previous[6:10]
        rate = [r / dt for r in rotation_log_floats(quat_relative_floats(q0, x[6:10]))]
        half = small_rotation_floats(0.5 * rate[0] * dt, 0.5 * rate[1] * dt, 0.5 * rate[2] * dt)
        R_mid = np.array(rotation_rows_floats(quat_multiply_floats(q0, half)))
        acceleration = np.array([(x[3] - previous[3]) / dt + 0.0, (x[4] - previous[4]) / dt + 0.0,
                                 (x[5] - previous[5]) / dt + self.params.gravity])
        return rate, R_mid.T @ acceleration

    def _wind_at(self, t: float) -> np.ndarray:
        self._wind_now = self._wind.velocity(t) if self._wind is not None else np.zeros(3)
        return self._wind_now

    def advance(self, plant, t: float, dt: float, command: np.ndarray, solve_time: float = 0.0) -> np.ndarray:
        """Hold ``command`` (computed at ``t``) over [t, t + dt) through the actuators, in this step's wind."""
        if self._base_parameters is None:
            if self.settings.ideal:
                return plant.step(command, dt)
            raise RuntimeError("FlightConditions.advance before plant_parameters: build the plant from this object")
        wind = self._wind_now.tobytes()
        if wind != self._wind_set or plant.p is not self._parameters_set:  # else the plant holds these already
            p = self._base_parameters.copy()
            p[plant.model.conditions.wind_velocity] = self._wind_now
            plant.set_parameters(p)
            self._wind_set, self._parameters_set = wind, plant.p
        pieces = (self._pipeline.segments(t, dt, command, solve_time) if self._pipeline is not None
                  else [(dt, np.asarray(command, float))])
        return plant.advance(pieces)

    def _flush_nees(self) -> None:
        """The NEES of the steps waiting for it: error^T P^-1 error by one stacked solve (each matrix is solved by the
        same LAPACK routine as alone; the filter never changes a covariance it has handed out)."""
        if not self._nees_pending:
            return
        rows, covariances, errors = zip(*self._nees_pending)
        errors = np.array(errors)
        solved = np.linalg.solve(np.array(covariances), errors[:, :, None])[:, :, 0]
        for row, error, x in zip(rows, errors, solved):
            self._rows[row][3] = float(error @ x)
        self._nees_pending = []

    def log(self) -> ConditionsLog:
        self._flush_nees()
        estimate = np.array([r[0] for r in self._rows]).reshape(-1, 13)
        wind = np.array([r[1] for r in self._rows]).reshape(-1, 3)
        if self._ekf is None:
            return ConditionsLog(estimate, wind, None, None)
        return ConditionsLog(estimate, wind, np.array([r[2] for r in self._rows]), np.array([r[3] for r in self._rows]))


def build_conditions(conditions: str | ConditionsSettings | None, scenario, params: FlexbeeParams,
                     seed: int = 0, *, compiled: bool | None = None) -> FlightConditions:
    """``simulate``'s entry point: ``None`` means the default preset (``lab``)."""
    return FlightConditions.for_scenario(DEFAULT_CONDITIONS if conditions is None else conditions, scenario, params,
                                         seed, compiled=compiled)
