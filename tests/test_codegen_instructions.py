"""flexbee bench codegen-instructions: the per-call callgrind profiles are read right (exclusive cost by
function, the inclusive cost of a call not counted twice; the median call as count_m4.c takes it)."""

from __future__ import annotations

from collections import Counter

import pytest

from flexbee_opt.bench.codegen_instructions import exclusive_by_function, summarise

#: A dump as callgrind writes it with --compress-strings=no: main costs 7 itself and calls f (100 inclusive,
#: of which g's 30), f's own 70.
DUMP = """version: 1
creator: callgrind-3.19.0
events: Ir
fl=a.c
fn=main
3 5
cfl=a.c
cfn=f
calls=1 10
4 100
5 2
fn=f
10 40
cfn=g
calls=2 20
11 30
12 30
fn=g
20 30
totals: 107
"""


def test_exclusive_costs_sum_to_the_total_and_leave_out_the_calls():
    costs = exclusive_by_function(DUMP)
    assert costs == Counter({"main": 7, "f": 70, "g": 30})
    assert sum(costs.values()) == 107


def test_median_call_is_the_151st_smallest_of_300():
    calls = [Counter({"solve": 1000 + k, "mix": 10}) for k in range(300)][::-1]
    summary = summarise(calls)
    assert summary["median"] == 1000 + 150 + 10
    assert summary["max"] == 1299 + 10
    assert summary["p99"] == 1000 + 296 + 10  # the ceil(0.99 x 300)-th smallest, as count_m4.c
    assert calls[summary["median_call_index"]]["solve"] == 1150
    assert summary["median_call_functions"]["solve"] == 1150
    with pytest.raises(ValueError, match="calls"):
        summarise([])
