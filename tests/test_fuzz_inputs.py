"""Property-based fuzzing of scene dumps and data/extract params through the real
engine (tests/support/fuzzing.py): every case exits 0 with valid outputs, or 1/2 with
a clean error naming the file or key and the outputs and lock untouched.
benchmarks/fuzz.py runs more cases and prints the counts."""
from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings

from tests.support.fuzzing import FuzzProject, cases

pytestmark = pytest.mark.slow

#: Cases per CI run (about 25 s here); derandomized, so every run tries the same ones.
EXAMPLES = 600


@pytest.fixture(scope="module")
def fuzz_project(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> FuzzProject:
    return FuzzProject.create(tmp_path_factory.mktemp("fuzz"), shared_data)


def test_mutated_dumps_and_params_fail_cleanly_or_pass(fuzz_project: FuzzProject) -> None:
    fp = fuzz_project

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(cases(fp.base))
    def one(case: tuple[str, dict, list[str]]) -> None:
        fp.check(*case)

    one()
    total = sum(fp.outcomes.values())
    assert total >= EXAMPLES  # the base case plus every example
    # both outcomes are exercised, and refusals come from many different fields
    assert fp.outcomes["ok"] > 50
    refused = [k for k in fp.outcomes if k.startswith("input refused")]
    assert len(refused) >= 10 and fp.outcomes["params refused (exit 2)"] > 10
