"""fast_frozen_init builds the same instances as the dataclass's own __init__, and they stay frozen."""

import dataclasses

import numpy as np
import pytest

from flexbee_opt.allocation.result import AllocationResult
from flexbee_opt.control.base import ControlOutput, Reference
from flexbee_opt.fast_dataclass import fast_frozen_init


def _twins():
    """The same frozen dataclass twice: with the stock __init__ and with fast_frozen_init's."""
    calls = []

    def make():
        @dataclasses.dataclass(frozen=True)
        class Sample:
            a: object
            b: float = 2.5
            c: list = dataclasses.field(default_factory=lambda: calls.append(1) or [0.0])

            def __post_init__(self):
                calls.append(("post", self.a))

        return Sample

    return make(), fast_frozen_init(make()), calls


@pytest.mark.parametrize("args, kwargs", [((1,), {}), ((1, 3.0), {}), ((1,), {"c": [7.0]}), ((), {"a": 4, "b": -1.0})])
def test_fast_init_equals_the_stock_init(args, kwargs):
    stock, fast, calls = _twins()
    expected, before = stock(*args, **kwargs), len(calls)
    got = fast(*args, **kwargs)
    assert got.__dict__ == expected.__dict__ and calls[before:] == calls[:before]  # factory and post-init alike
    assert dataclasses.astuple(got) == dataclasses.astuple(expected)
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.a = 5
    with pytest.raises(TypeError):
        fast()  # a required field missing, as the stock __init__
    assert fast(*args, **kwargs).c is not fast(*args, **kwargs).c or "c" in kwargs  # a fresh default each time


def test_fast_init_refuses_what_it_does_not_handle():
    @dataclasses.dataclass
    class Mutable:
        a: int

    @dataclasses.dataclass(frozen=True)
    class KeywordOnly:
        a: int = dataclasses.field(kw_only=True)

    for cls in (Mutable, KeywordOnly):
        with pytest.raises(TypeError):
            fast_frozen_init(cls)


def test_the_loop_classes_keep_their_defaults():
    """Reference's default factories still give fresh arrays, ControlOutput's defaults are kept."""
    one, two = Reference(np.zeros(3)), Reference(np.zeros(3))
    assert np.array_equal(one.attitude, [1.0, 0.0, 0.0, 0.0]) and one.attitude is not two.attitude
    out = ControlOutput(commands=np.zeros(12), wrench=np.zeros(6))
    assert (out.status, out.message, out.solve_time, out.iterations, out.allocation) == ("ok", "", 0.0, 0, None)
    assert "extras" in AllocationResult.__init__.__code__.co_varnames
