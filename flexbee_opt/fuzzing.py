"""Property-based fuzzing (hypothesis) of the inputs users control: the demands CSV reader, the TOML
loaders (parameters, scenarios) and the allocators under random valid parameters.

Each property states what must hold for *any* input: readers either refuse with a ValueError naming
the problem or return finite values; allocators never output a non-finite number, a tilt beyond
alpha_max, a thrust outside [T_min, T_max] or a servo angle beyond its travel, and the constrained
ones (qp, exact, pinv with clipping) break no limit. :func:`run` runs one property for a number of
examples; tests/test_fuzz.py runs a small profile, ``benchmarks/bench_fuzz.py`` >= 10^4 examples.
Needs the ``dev`` extra (hypothesis).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .allocation import make_allocator
from .params import FlexbeeParams
from .scenarios import PROBLEMS_DIR, load_scenario

#: A constrained allocator "breaks no limit" to this [N] (solver tolerances, clipping round-off).
LIMIT_TOLERANCE = 1e-6
#: Allocators fuzzed with random parameters, by label: (registered name, options, constrained).
ALLOCATORS = {"pinv": ("pinv", {}, False), "pinv-clip": ("pinv", {"saturate": "clip"}, True),
              "qp": ("qp", {}, True)}
DEMANDS_PER_EXAMPLE = 8

_FIELDS = [name for name, *_ in FlexbeeParams.describe()]


@st.composite
def valid_params(draw) -> FlexbeeParams:
    """thrust_min in [0, thrust_max), alpha_max up to what the servo travel allows (and < 90 deg)."""
    thrust_max = draw(st.floats(1.0, 20.0))
    thrust_min = draw(st.one_of(st.just(0.0), st.floats(0.0, 0.999))) * thrust_max
    reel = draw(st.floats(0.004, 0.03))
    travel = draw(st.floats(0.2, math.pi))
    reach = min(reel * travel / FlexbeeParams().rope_radius, 1.5)
    alpha_max = draw(st.one_of(st.just(1.0), st.floats(0.02, 1.0))) * reach
    return FlexbeeParams(thrust_min=thrust_min, thrust_max=thrust_max, reel_radius=reel, servo_travel=travel,
                         alpha_max=alpha_max)


_EXTREME = st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 1e308, -1e308, 1e30, -1e30])
demand = st.lists(st.one_of(st.floats(-60.0, 60.0), st.floats(-1e6, 1e6), _EXTREME), min_size=6, max_size=6)


def check_commands(result, params: FlexbeeParams, constrained: bool) -> None:
    """No output non-finite; no commanded tilt, thrust or servo angle beyond its limit."""
    for name in ("forces", "alpha", "beta", "thrust", "omega", "ropes", "servo_angles", "wrench_achieved"):
        value = getattr(result, name)
        if not np.isfinite(value).all():
            raise AssertionError(f"{result.method}: non-finite {name} = {value} ({result.status})")
    if not math.isfinite(result.limit_violation):
        raise AssertionError(f"{result.method}: non-finite limit_violation")
    if result.alpha.min() < 0.0 or result.alpha.max() > params.alpha_max:
        raise AssertionError(f"{result.method}: tilt {result.alpha} beyond [0, {params.alpha_max}]")
    if result.thrust.min() < params.thrust_min or result.thrust.max() > params.thrust_max:
        raise AssertionError(f"{result.method}: thrust {result.thrust} outside [{params.thrust_min}, "
                             f"{params.thrust_max}]")
    if np.abs(result.servo_angles).max() > params.servo_travel:
        raise AssertionError(f"{result.method}: servo {np.abs(result.servo_angles).max()} beyond "
                             f"{params.servo_travel}")
    if constrained and result.limit_violation > LIMIT_TOLERANCE:
        raise AssertionError(f"{result.method}: breaks a limit by {result.limit_violation} N ({result.status})")


def allocators_property(example) -> None:
    params, demands = example
    for name, options, constrained in ALLOCATORS.values():
        allocator = make_allocator(name, params, **options)
        previous = None
        for wrench in demands:
            result = allocator.allocate(wrench, previous=previous)
            check_commands(result, params, constrained)
            previous = result


_EXACT: dict[float, object] = {}


def exact_property(example) -> None:
    """exact is ~0.1 s to build: fuzzed over demands at the default parameters and thrust_min = 0."""
    thrust_min, wrench = example
    params = FlexbeeParams(thrust_min=thrust_min)
    if thrust_min not in _EXACT:
        _EXACT[thrust_min] = make_allocator("exact", params)
    check_commands(_EXACT[thrust_min].allocate(wrench), params, True)


_CELL = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.integers().map(str),
                  st.text(max_size=8), st.sampled_from(["1_000", "0x10", "inf", "-nan", "", " 3 ", "1e999", "+.5"]))


@st.composite
def demands_csv(draw) -> bytes:
    columns = draw(st.permutations(["fx", "fy", "fz", "mx", "my", "mz", "note"]))
    columns = [draw(st.sampled_from([c, c.upper(), f" {c} "])) for c in columns[:draw(st.integers(4, 7))]]
    if draw(st.booleans()):
        columns.append(draw(st.sampled_from(columns)))  # a duplicated column
    lines = [",".join(columns)] + [",".join(draw(st.lists(_CELL, max_size=8)).__iter__()) for _ in
                                   range(draw(st.integers(0, 6)))]
    text = "\n".join(line.replace("\n", " ").replace("\r", " ") for line in lines) + "\n"
    return (b"\xef\xbb\xbf" if draw(st.booleans()) else b"") + text.encode("utf-8", "surrogatepass")


def csv_property(data: bytes, folder: Path) -> None:
    from .cli.allocate import UnreadableInput, read_demands

    path = folder / "demands.csv"
    path.write_bytes(data)
    try:
        rows = read_demands(path)
    except UnreadableInput as error:
        if not str(error):
            raise AssertionError("refusal without a reason") from error
        return
    for row in rows:
        if row.wrench is None:
            if not row.problem:
                raise AssertionError("invalid row without a reason")
        elif len(row.wrench) != 6 or not all(math.isfinite(v) for v in row.wrench):
            raise AssertionError(f"row read as {row.wrench}")


_TOML_VALUE = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6), st.booleans(),
                        st.text(max_size=6), st.lists(st.floats(-10, 10), max_size=5))


def params_property(changes: dict, folder: Path) -> None:
    """Parameters from a TOML file: refused with a ValueError, or valid and written back unchanged."""
    path = folder / "params.toml"
    path.write_bytes(tomli_w.dumps(changes).encode())
    try:
        params = FlexbeeParams.from_toml(path)
    except ValueError as error:
        if not str(error):
            raise AssertionError("refusal without a reason") from error
        return
    if params.alpha_max > params.alpha_reachable * (1 + 1e-12) or not 0 <= params.thrust_min < params.thrust_max:
        raise AssertionError(f"invalid parameters accepted: {changes}")
    params.to_toml(path)
    if FlexbeeParams.from_toml(path) != params:
        raise AssertionError("TOML round trip changed the parameters")


def _circle_table() -> dict:
    import tomllib

    return tomllib.loads((PROBLEMS_DIR / "circle.toml").read_text())


_SCENARIO_KEYS = [(None, "duration"), (None, "control_period"), (None, "name"), ("plant", "thrust_lag"),
                  ("plant", "method"), ("plant", "servo_dynamics"), ("path", "radius"), ("path", "speed"),
                  ("path", "centre"), ("attitude", "yaw_deg"), (None, "unknown_key")]


def scenario_property(example, folder: Path) -> None:
    """A scenario with one value changed: loads (then its numbers are finite) or a ValueError names it."""
    (section, key), value = example
    table = _circle_table()
    (table if section is None else table[section])[key] = value
    path = folder / "scenario.toml"
    path.write_bytes(tomli_w.dumps(table).encode())
    try:
        scenario = load_scenario(path)
    except ValueError as error:
        if not str(error):
            raise AssertionError("refusal without a reason") from error
        return
    if not (math.isfinite(scenario.duration) and math.isfinite(scenario.control_period)):
        raise AssertionError(f"non-finite timing accepted: {section}.{key} = {value!r}")
    if not isinstance(scenario.plant.thrust_lag, bool):
        raise AssertionError("thrust_lag not a boolean")


@dataclass(frozen=True)
class Property:
    strategy: st.SearchStrategy
    check: Callable
    needs_folder: bool = False


PROPERTIES = {
    "allocators": Property(st.tuples(valid_params(), st.lists(demand, min_size=1, max_size=DEMANDS_PER_EXAMPLE)),
                           allocators_property),
    "exact": Property(st.tuples(st.sampled_from([0.0, 0.2]), demand), exact_property),
    "csv": Property(demands_csv(), csv_property, needs_folder=True),
    "params_toml": Property(st.dictionaries(st.sampled_from(_FIELDS + ["not_a_field"]), _TOML_VALUE, max_size=4),
                            params_property, needs_folder=True),
    "scenario_toml": Property(st.tuples(st.sampled_from(_SCENARIO_KEYS), _TOML_VALUE), scenario_property,
                              needs_folder=True),
}


def run(name: str, examples: int, *, seed: int | None = 0) -> int:
    """Run property ``name`` on ``examples`` generated inputs; return how many ran (raises on a failure)."""
    prop = PROPERTIES[name]
    count = [0]
    with tempfile.TemporaryDirectory() as folder:
        @settings(max_examples=examples, deadline=None, database=None, derandomize=seed is not None,
                  suppress_health_check=list(HealthCheck))
        @given(prop.strategy)
        def check(example):
            count[0] += 1
            if prop.needs_folder:
                prop.check(example, Path(folder))
            else:
                prop.check(example)

        check()
    return count[0]
