"""The one simulation plant every controller and benchmark runs against.

A CasADi ``integrator`` over one control period, the period itself a parameter so one integrator
serves any ``dt``: SUNDIALS cvodes (variable step, default) or fixed-step RK4 (CasADi's ``rk``, or the same steps
as compiled C when a compiler is on PATH: :mod:`flexbee_opt.plant_compiled`, a whole :meth:`Plant.advance` of a
control period's pieces in one call).
After each step the quaternion is renormalised (the ODE keeps it unit only up to integration error).
Non-finite inputs raise ``ValueError`` before the state is touched; a step whose result is not
finite raises ``FloatingPointError`` and leaves the state as it was.

Threads: a plant carries its state (and CasADi's integrator its workspace) from step to step, so
``step``/``reset``/``set_parameters`` refuse a second thread entering while another is inside with
:class:`~flexbee_opt.concurrency.ConcurrentUseError` (one plant per thread; docs/reliability.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .concurrency import exclusive, init_guard
from . import native, plant_compiled
from .dynamics import FlexbeeModel
from .floats import FLOAT

METHODS = ("cvodes", "rk4")


@dataclass(frozen=True)
class PlantHistory:
    """Times [s] (n), states (n x nx) and the inputs applied from each time on ((n-1) x nu)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray


class Plant:
    """Integrates ``model.f`` with parameters ``p`` (defaults: the model's own mass, inertia, no wind).

    ``rk4_steps`` is the number of RK4 steps per call of :meth:`step`; with ``rk4_max_step`` [s] instead,
    a call of ``dt`` takes ceil(dt / rk4_max_step) steps (the actuator pipeline's short pieces of a period
    then cost a step or two, not ``rk4_steps`` each; one integrator per step count, built on first use).
    ``abstol`` and ``reltol`` are cvodes' tolerances.

    ``compiled`` (rk4 only): the same RK4 steps as generated C, a whole :meth:`advance` in one call
    (:mod:`flexbee_opt.plant_compiled`; equal to CasADi's ``rk`` to round-off). None (default): when a C compiler
    is on PATH (a build that fails there is logged and falls back); False: CasADi's ``rk`` integrator; True:
    compiled or an error.
    """

    def __init__(self, model: FlexbeeModel, p=None, *, method: str = "cvodes", rk4_steps: int = 4,
                 abstol: float = 1e-10, reltol: float = 1e-10, rk4_max_step: float | None = None,
                 compiled: bool | None = None):
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if int(rk4_steps) < 1:
            raise ValueError(f"rk4_steps must be >= 1, got {rk4_steps!r}")
        if rk4_max_step is not None and not (np.isfinite(rk4_max_step) and rk4_max_step > 0):
            raise ValueError(f"rk4_max_step must be a positive number of seconds, got {rk4_max_step!r}")
        init_guard(self, "plant")
        self.model, self.method = model, method
        self.p = self._checked("p", model.default_parameters() if p is None else p, model.np)
        x, u, prm, dt = ca.MX.sym("x", model.nx), ca.MX.sym("u", model.nu), ca.MX.sym("p", model.np), ca.MX.sym("dt")
        # Time is scaled to [0, 1] so that dt is an ordinary parameter of one integrator.
        dae = {"x": x, "p": ca.vertcat(u, prm, dt), "ode": dt * model.f(x, u, prm)}
        self._dae, self._max_step = dae, (None if method == "cvodes" else rk4_max_step)
        self._rk4_steps, self._integrator, self._compiled = int(rk4_steps), None, None
        if method == "rk4":
            self._compiled = native.kernels_or_none(lambda: plant_compiled.CompiledRk4(model), compiled, "plant")
        if method == "cvodes":
            self._integrator = ca.integrator("flexbee_plant", "cvodes", dae, 0.0, 1.0,
                                             {"abstol": abstol, "reltol": reltol, "max_num_steps": 100000})
        elif self._compiled is None:
            self._integrator = self._rk4(int(rk4_steps))
        self._rk4_by_steps = {}
        self._written = None  # (h, renormalisation flags) the compiled plant's buffers hold
        self._p_loaded = None  # the bytes of the p they hold
        self.reset(model.hover_state())

    @property
    def compiled(self) -> bool:
        """True when the plant runs the compiled RK4 (see the class docstring)."""
        return self._compiled is not None

    def _rk4(self, steps: int):
        return ca.integrator("flexbee_plant", "rk", self._dae, 0.0, 1.0,
                             {"number_of_finite_elements": steps, "simplify": True})

    def _steps_for(self, dt: float) -> int:
        if self._max_step is None:
            return self._rk4_steps
        return max(1, math.ceil(dt / self._max_step * (1 - 1e-9)))  # 0.02 / 0.005 is 4 steps, not 5

    def _integrator_for(self, dt: float):
        if self._max_step is None:
            return self._integrator
        steps = self._steps_for(dt)
        if steps not in self._rk4_by_steps:
            self._rk4_by_steps[steps] = self._rk4(steps)
        return self._rk4_by_steps[steps]

    @staticmethod
    def _checked(name: str, value, size: int) -> np.ndarray:
        if type(value) is np.ndarray and value.shape == (size,) and value.dtype is FLOAT:
            array = value  # already a float vector (every step's input): no conversion
        else:
            array = np.asarray(value, dtype=float).reshape(-1)
            if array.size != size:
                raise ValueError(f"{name} must have {size} entries, got {array.size}")
        if not all(map(math.isfinite, array.tolist())):  # on Python floats: a tenth of np.isfinite(...).all()'s cost
            raise ValueError(f"{name} has non-finite entries at indices {np.flatnonzero(~np.isfinite(array)).tolist()}")
        return array

    @exclusive
    def reset(self, x0, t0: float = 0.0) -> np.ndarray:
        x0 = self._checked("x0", x0, self.model.nx).copy()
        q = x0[self.model.state.quaternion]
        norm = np.linalg.norm(q)
        if norm < 1e-9:
            raise ValueError("x0 quaternion must be non-zero")
        x0[self.model.state.quaternion] = q / norm
        self.x, self.t = x0, float(t0)
        self._t, self._x, self._u = [self.t], [x0.copy()], []
        return x0.copy()

    @exclusive
    def set_parameters(self, p) -> None:
        """Change mass, inertia or wind mid-run (a disturbance or a payload)."""
        self.p = self._checked("p", p, self.model.np)

    @exclusive
    def step(self, u, dt: float) -> np.ndarray:
        """Hold input ``u`` for ``dt`` seconds; return the new state."""
        return self._advance([(dt, u)])

    @exclusive
    def advance(self, pieces) -> np.ndarray:
        """Hold each (duration [s], input) of ``pieces`` in turn (a control period cut by the actuator pipeline);
        return the final state. The same as :meth:`step` piece by piece; the compiled plant does it in one call.
        A piece that fails keeps the state (and history) of the pieces before it."""
        return self._advance(pieces)

    def _advance(self, pieces) -> np.ndarray:
        checked = []
        for dt, u in pieces:
            if not (math.isfinite(dt) and dt > 0):
                raise ValueError(f"dt must be a positive finite number, got {dt!r}")
            checked.append((float(dt), self._checked("u", u, self.model.nu)))
        if not checked:
            raise ValueError("advance needs at least one (duration, input) piece")
        if self._compiled is None:
            for dt, u in checked:
                self._integrate(u, dt)
            return self.x.copy()
        return self._integrate_compiled(checked)

    def _integrate_compiled(self, pieces) -> np.ndarray:
        c = self._compiled
        loaded = self.p.tobytes()
        if loaded != self._p_loaded:  # the buffer holds p already otherwise (the same bytes)
            c.p[:] = self.p
            self._p_loaded = loaded
        queue = [(dt, u, self._steps_for(dt)) for dt, u in pieces]
        inputs = c.u.T  # (sub-step, nu) rows of the column-major input buffer: one assignment per piece
        while queue:
            c.x[:] = self.x
            column, ends = 0, []  # ends: (column of the piece's last sub-step, duration, input)
            lengths, flags = [], []  # the sub-steps' h and renormalisation flags, written once below
            while queue and column + queue[0][2] <= plant_compiled.MAX_SUBSTEPS:
                dt, u, steps = queue.pop(0)
                inputs[column:column + steps] = u
                lengths += [dt / steps] * steps
                flags += [0.0] * (steps - 1) + [1.0]
                column += steps
                ends.append((column - 1, dt, u))
            if not ends:  # a piece longer than one call: its own sub-steps, renormalised at its end only
                self._integrate_long_piece(*queue.pop(0))
                self._written = None
                continue
            if (lengths, flags) != self._written:  # the buffers still hold them from the last call otherwise
                c.h[:column], c.renormalise[:column] = lengths, flags
                self._written = (lengths, flags)
            states = c.run(column)
            finite = bool(np.isfinite(states).all())  # else _accept refuses the first non-finite piece
            for j, dt, u in ends:
                self._accept(states[:, j].copy(), u, dt, finite)
        return self.x.copy()

    def _integrate_long_piece(self, dt: float, u: np.ndarray, steps: int) -> np.ndarray:
        c, state = self._compiled, self.x
        for first in range(0, steps, plant_compiled.MAX_SUBSTEPS):
            n = min(plant_compiled.MAX_SUBSTEPS, steps - first)
            c.x[:] = state
            c.u[:, :n] = u[:, None]
            c.h[:n] = dt / steps
            c.renormalise[:n] = 0.0
            state = c.run(n)[:, n - 1].copy()
        if np.isfinite(state).all():
            quaternion = self.model.state.quaternion
            state[quaternion] /= np.linalg.norm(state[quaternion])
        return self._accept(state, u, dt)

    def _accept(self, x_new: np.ndarray, u: np.ndarray, dt: float, finite: bool = False) -> np.ndarray:
        """Take a piece's end state (already renormalised) as the plant's, or refuse a non-finite one
        (``finite``: already checked); returns the new state (the plant's own array: callers copy it out)."""
        if not (finite or np.isfinite(x_new).all()):
            raise FloatingPointError(f"plant step from t={self.t:.4f} s gave a non-finite state; state kept")
        self.x, self.t = x_new, self.t + dt
        self._t.append(self.t)
        self._x.append(x_new.copy())
        self._u.append(u.copy())
        return x_new

    def _integrate(self, u: np.ndarray, dt: float) -> np.ndarray:
        result = self._integrator_for(dt)(x0=self.x, p=np.concatenate([u, self.p, [dt]]))
        x_new = np.array(result["xf"]).reshape(-1)
        if np.isfinite(x_new).all():
            quaternion = self.model.state.quaternion
            x_new[quaternion] /= np.linalg.norm(x_new[quaternion])
        return self._accept(x_new, u, dt)

    @property
    def history(self) -> PlantHistory:
        u = np.array(self._u) if self._u else np.zeros((0, self.model.nu))
        return PlantHistory(t=np.array(self._t), x=np.array(self._x), u=u)
