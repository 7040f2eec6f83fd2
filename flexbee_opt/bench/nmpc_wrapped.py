"""Issue 13's wrapped robustness test: PID and NMPC reading a noisy state, their commands acting a period late.

The controller's ``compute()`` is wrapped (:class:`NoisyAndLate`): Gaussian noise is added to the state it
reads, and the command it returns is applied one control period later. The flights themselves run under
``ideal`` conditions, so the wrapper is the only source of error, as in the issue's table. Rows: the true
state on time; the issue's noise (1 mm, 1 cm/s, 0.2 deg, 0.01 rad/s, 1 sigma) a period late; that noise on
time; no noise a period late; twice that noise a period late (the issue's target: no tumble, no fallback).
The NMPC is told the delay it flies with (``delay=`` one period when late, 0 when not); the PID is not.

Run: ``flexbee bench nmpc-wrapped [--quick] [--seeds 3] [--scenarios circle_fast transition] [--jobs 1]``;
writes nmpc_wrapped.{json,md}.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from . import write_report

#: the issue's 1-sigma read noise: position [m], velocity [m/s], attitude [rad] (each axis), body rate [rad/s]
ISSUE_NOISE = (1e-3, 1e-2, np.radians(0.2), 1e-2)
SCENARIOS = ("circle_fast", "transition")
CONTROLLERS = ("pid", "nmpc")
#: what lost means here: the thresholds the campaigns use for a crash
LOST_POSITION_M, LOST_ATTITUDE_DEG = 2.0, 90.0


@dataclass(frozen=True)
class Setting:
    label: str
    noise_scale: float  # times ISSUE_NOISE
    late: bool  # command applied one control period after the state it was computed from


SETTINGS = (Setting("true state, on time", 0.0, False),
            Setting("issue noise, one period late", 1.0, True),
            Setting("issue noise, on time", 1.0, False),
            Setting("no noise, one period late", 0.0, True),
            Setting("twice the issue noise, one period late", 2.0, True))
TARGET = SETTINGS[-1].label


class NoisyAndLate:
    """Wraps a controller: Gaussian noise (``sigma`` = position, velocity, angle, rate; 1 sigma each axis) on
    the state it reads, and, when ``late``, its command applied one period after it was computed (the first
    period holds the inner controller's first command). The status reported is the current solve's, so a
    fallback is counted when it happens."""

    def __init__(self, inner, sigma, *, late: bool, seed: int):
        self.inner, self.sigma, self.late = inner, tuple(float(s) for s in sigma), bool(late)
        self.rng = np.random.default_rng(seed)
        self.dt = inner.dt
        self.name = getattr(inner, "name", type(inner).__name__)
        self._pending = None

    def reset(self, x0, t0=0.0):
        self.inner.reset(x0, t0)
        self._pending = None

    def read(self, x) -> np.ndarray:
        """``x`` with this wrapper's noise: additive on position, velocity and rate, a small rotation on the
        attitude (a body-frame perturbation, so the quaternion stays unit)."""
        from ..rotations import quat_from_euler, quat_multiply_np

        position, velocity, angle, rate = self.sigma
        x = np.array(x, dtype=float)
        x[0:3] += position * self.rng.standard_normal(3)
        x[3:6] += velocity * self.rng.standard_normal(3)
        x[6:10] = quat_multiply_np(x[6:10], quat_from_euler(*(angle * self.rng.standard_normal(3))))
        x[10:13] += rate * self.rng.standard_normal(3)
        return x

    def compute(self, t, x, reference):
        out = self.inner.compute(t, self.read(x), reference)
        if not self.late:
            return out
        previous, self._pending = self._pending, out
        return out if previous is None else dataclasses.replace(previous, status=out.status)


@dataclass(frozen=True)
class Flight:
    scenario: str
    controller: str
    setting: str
    seed: int
    rmse_m: float
    max_attitude_error_deg: float
    max_position_error_m: float
    fallbacks: int
    lost: bool
    wall_s: float
    simulated_s: float


def fly(scenario_name: str, controller: str, setting: Setting, seed: int, duration: float | None) -> Flight:
    from ..metrics import compute_metrics
    from ..params import FlexbeeParams
    from ..scenarios import load_scenario
    from ..simulation import PlantFailure, build_controller, simulate

    logging.getLogger("flexbee_opt.control.nmpc").setLevel(logging.ERROR)  # fallbacks are counted, not printed
    scenario = load_scenario(scenario_name)
    params = FlexbeeParams()
    options = {"delay": scenario.control_period if setting.late else 0.0} if controller == "nmpc" else None
    inner = build_controller(controller, scenario, params, nmpc_options=options)
    sigma = tuple(setting.noise_scale * s for s in ISSUE_NOISE)
    wrapped = NoisyAndLate(inner, sigma, late=setting.late, seed=seed)
    started = time.perf_counter()
    failed = False
    try:
        log = simulate(scenario, wrapped, duration=duration, conditions="ideal", seed=seed)
    except PlantFailure as failure:
        log, failed = failure.log, True
    m = compute_metrics(log)
    lost = failed or not (m.max_position_error_m <= LOST_POSITION_M and m.max_attitude_error_deg <= LOST_ATTITUDE_DEG)
    return Flight(scenario_name, controller, setting.label, seed, m.rmse_position_m, m.max_attitude_error_deg,
                  m.max_position_error_m, m.steps_fallback if controller == "nmpc" else 0, bool(lost),
                  time.perf_counter() - started, log.simulated_time)


def summarise(flights: list[Flight]) -> list[dict]:
    """One row per scenario x setting x controller: medians and worst over the seeds, fallbacks, losses."""
    rows = []
    keys = dict.fromkeys((f.scenario, f.setting, f.controller) for f in flights)
    for scenario, setting, controller in keys:
        group = [f for f in flights if (f.scenario, f.setting, f.controller) == (scenario, setting, controller)]
        rmse = np.array([f.rmse_m for f in group])
        attitude = np.array([f.max_attitude_error_deg for f in group])
        rows.append({"scenario": scenario, "setting": setting, "controller": controller, "seeds": len(group),
                     "rmse_median_m": float(np.median(rmse)), "rmse_max_m": float(rmse.max()),
                     "max_attitude_error_deg": float(attitude.max()),
                     "fallbacks": int(sum(f.fallbacks for f in group)),
                     "flights_lost": int(sum(f.lost for f in group))})
    return rows


def target_met(rows: list[dict]) -> bool:
    """The issue's target: at twice the noise with one period of delay, no NMPC flight lost or fallen back."""
    target = [r for r in rows if r["setting"] == TARGET and r["controller"] == "nmpc"]
    return bool(target) and all(r["flights_lost"] == 0 and r["fallbacks"] == 0 for r in target)


def markdown(rows: list[dict], seeds: list[int]) -> str:
    lines = [f"Issue 13's wrapped test under `ideal`, seeds {seeds[0]}-{seeds[-1]}: the controller reads the true "
             "state plus Gaussian noise (issue noise: 1 mm, 1 cm/s, 0.2 deg, 0.01 rad/s, 1 sigma) and its command "
             "acts when stated. Position RMSE median (worst) over the seeds, max attitude error over the seeds, "
             "NMPC fallback steps, flights lost (> 2 m or > 90 deg, or the plant failed).", "",
             "| scenario | read / acts | PID RMSE cm | PID max att deg | PID lost | NMPC RMSE cm | NMPC max att deg "
             "| NMPC fallbacks | NMPC lost |", "|---|---|---|---|---|---|---|---|---|"]
    by = {(r["scenario"], r["setting"], r["controller"]): r for r in rows}
    for scenario, setting in dict.fromkeys((r["scenario"], r["setting"]) for r in rows):
        cells = []
        for controller in CONTROLLERS:
            r = by.get((scenario, setting, controller))
            if r is None:
                cells += ["-"] * (3 if controller == "pid" else 4)
                continue
            cells += [f"{100 * r['rmse_median_m']:.2f} ({100 * r['rmse_max_m']:.2f})", f"{r['max_attitude_error_deg']:.2f}"]
            cells += [str(r["fallbacks"])] if controller == "nmpc" else []
            cells += [str(r["flights_lost"])]
        lines.append(f"| {scenario} | {setting} | " + " | ".join(cells) + " |")
    verdict = "met" if target_met(rows) else "NOT met"
    lines += ["", f"Target (issue 13: no tumble and no fallback at twice the noise, one period late): {verdict}.", ""]
    return "\n".join(lines)


def main(*, quick: bool = False, out="benchmarks/results", seed: int = 0, seeds: int | None = None,
         scenarios=None, jobs: int = 1) -> int:
    seeds = 1 if quick and seeds is None else (3 if seeds is None else int(seeds))
    if seeds < 1:
        raise ValueError(f"seeds must be at least 1, got {seeds}")
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    duration = 2.0 if quick else None
    scenarios = tuple(scenarios or SCENARIOS)
    started = time.perf_counter()
    tasks = [(s, c, setting, k, duration) for s in scenarios for setting in SETTINGS for k in range(seed, seed + seeds)
             for c in CONTROLLERS]
    if jobs == 1:
        flights = [fly(*task) for task in tasks]
    else:
        fly(scenarios[0], "nmpc", SETTINGS[0], seed, 0.04)  # build (or load) the compiled NMPC before the workers
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            flights = list(pool.map(fly, *zip(*tasks)))
    rows = summarise(flights)
    seed_list = list(range(seed, seed + seeds))
    report = {"benchmark": "nmpc_wrapped", "conditions": "ideal", "seeds": seed_list, "duration_s": duration,
              "issue_noise_sigma": {"position_m": ISSUE_NOISE[0], "velocity_m_s": ISSUE_NOISE[1],
                                    "angle_rad": ISSUE_NOISE[2], "rate_rad_s": ISSUE_NOISE[3]},
              "settings": [dataclasses.asdict(s) for s in SETTINGS], "target_met": target_met(rows), "jobs": jobs,
              "machine_cores": os.cpu_count(), "load_average_end": os.getloadavg()[0],
              "wall_s": time.perf_counter() - started, "rows": rows, "flights": [f.__dict__ for f in flights]}
    write_report(out, "nmpc_wrapped", report, markdown(rows, seed_list))
    return 0
