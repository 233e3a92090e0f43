"""Telemetry record arrays: joining them (``concat_records``) is ``np.concatenate``, field for field."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from control_core.runtime.telemetry import TELEMETRY_DTYPE, concat_records, empty_records


@given(st.lists(st.tuples(st.integers(0, 40), st.integers(1, 3)), max_size=12), st.integers(0, 2**31))
def test_concat_records_equals_numpy_concatenate_field_for_field(parts: list[tuple[int, int]], seed: int) -> None:
    rng = np.random.default_rng(seed)
    chunks = []
    for n, step in parts:
        r = empty_records(n * step)
        for name in TELEMETRY_DTYPE.names or ():
            kind = TELEMETRY_DTYPE[name].kind
            r[name] = rng.normal(size=len(r)) if kind == "f" else rng.integers(0, 100, size=len(r))
        chunks.append(r[::step])  # strided views too
    joined = concat_records(chunks)
    ref = np.concatenate(chunks) if chunks else np.zeros(0, TELEMETRY_DTYPE)
    assert joined.dtype == TELEMETRY_DTYPE and len(joined) == len(ref)
    for name in TELEMETRY_DTYPE.names or ():
        assert np.array_equal(joined[name], ref[name], equal_nan=True), name
    if len(chunks) > 1:
        assert not any(np.shares_memory(joined, c) for c in chunks), "a new array"


def test_concat_records_joins_any_one_structured_dtype_and_leaves_mixed_ones_to_numpy() -> None:
    small = np.dtype([("tick", "i8"), ("x", "f4")])
    a, b = np.zeros(3, small), np.zeros(2, small)
    a["tick"], b["tick"], a["x"], b["x"] = [1, 2, 3], [4, 5], [0.5, 1.5, 2.5], [3.5, 4.5]
    joined = concat_records([a, b[::-1]])
    assert joined.dtype == small and joined.tolist() == np.concatenate([a, b[::-1]]).tolist()
    wider = np.zeros(1, [("tick", "i8"), ("x", "f8")])
    assert concat_records([a, wider]).dtype == np.concatenate([a, wider]).dtype
