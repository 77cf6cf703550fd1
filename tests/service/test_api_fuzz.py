"""The whole API fuzzed from its own OpenAPI document (schemathesis): no input gets a server error.

Every operation of the v1 and Personalizer routes gets schemathesis' generated requests, valid
(positive) and invalid (negative) ones, against a real ``sdm serve``; each must be answered below
500. Bounded: a fixed number of examples per operation and mode, derandomized, so a run takes
about a minute and gives the same requests each time.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.core.result import Ok

from tests.servers import Service, running

EXAMPLES = 20


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    service = Service(tmp_path_factory.mktemp("fuzzed"))
    with running(service):
        yield service


@pytest.mark.slow
@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_no_request_gets_a_server_error(fuzzed: Service, mode: GenerationMode) -> None:
    schema = schemathesis.openapi.from_url(f"{fuzzed.url}/openapi.json")
    operations = [result.ok() for result in schema.get_all_operations() if isinstance(result, Ok)]
    assert len(operations) > 20  # v1, operations and both Personalizer forms
    failures: list[str] = []
    for operation in operations:

        @settings(
            max_examples=EXAMPLES,
            deadline=None,
            derandomize=True,
            suppress_health_check=list(HealthCheck),
            database=None,
        )
        @given(case=operation.as_strategy(generation_mode=mode))
        def no_server_error(case: Any) -> None:
            response = case.call(base_url=fuzzed.url, timeout=30)
            if response.status_code >= 500:
                failures.append(f"{case.method} {case.formatted_path}: {response.text[:300]}")

        try:
            no_server_error()
        except Unsatisfiable:  # no invalid request exists (no parameters, no body)
            assert mode is GenerationMode.NEGATIVE
    assert failures == []
