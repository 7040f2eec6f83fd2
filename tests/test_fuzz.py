"""The fuzz suite's small profile (flexbee_opt/fuzzing.py): any input is refused with a reason or
gives finite commands within every limit. The 10^4-example profile: benchmarks/bench_fuzz.py."""

import pytest

from flexbee_opt import fuzzing

SMALL = {"allocators": 25, "exact": 15, "csv": 60, "params_toml": 80, "scenario_toml": 40}


@pytest.mark.parametrize("name", sorted(SMALL))
def test_property_holds_on_the_small_profile(name):
    assert fuzzing.run(name, SMALL[name]) >= 1
