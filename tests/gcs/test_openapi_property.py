"""Property run over the OpenAPI schema: random paths, params and bodies never give a 5xx."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs.app import create_app
from tests.support.gcs import gcs_client, settings_for
from tests.support.timing import slow

pytestmark = [pytest.mark.broker, pytest.mark.timeout(60)]

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats() | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)
segment = st.one_of(
    st.integers(-5, 70000).map(str), st.text(alphabet="abc0123456789-_%.", min_size=1, max_size=12)
)


def operations() -> list[tuple[str, str]]:
    schema = create_app(settings_for(1, Path("/nonexistent/db"))).openapi()
    return [(m.upper(), p) for p, ops in schema["paths"].items() for m in ops]


async def test_no_5xx_anywhere(any_broker: Any, tmp_path: Path) -> None:
    ops = operations()
    assert len(ops) >= 14
    async with gcs_client(
        settings_for(any_broker.port, tmp_path / "p.sqlite", ack_timeout_s=0.2, retry_s=0.1)
    ) as client:
        loop_results: list[tuple[str, str, int]] = []

        @settings(
            max_examples=150,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            database=None,
        )
        @given(
            op=st.sampled_from(ops),
            params=st.lists(segment, min_size=3, max_size=3),
            body=json_values,
            query=st.dictionaries(
                st.sampled_from(["frames", "filename", "x"]), segment, max_size=2
            ),
        )
        def run(op: tuple[str, str], params: list[str], body: Any, query: dict[str, str]) -> None:
            method, path = op
            for name, value in zip(["{show_id}", "{sysid}", "{x}"], params, strict=True):
                path = path.replace(name, value)
            path = path.removeprefix("/api/v1")
            content = json.dumps(body).encode()
            fut = asyncio.run_coroutine_threadsafe(
                client.request(method, path, content=content, params=query), loop
            )
            r = fut.result(timeout=slow(20))
            loop_results.append((method, path, r.status_code))
            assert r.status_code < 500, (method, path, body, r.text)

        loop = asyncio.get_running_loop()
        await asyncio.to_thread(run)
        assert any(s == 422 for _, _, s in loop_results)
