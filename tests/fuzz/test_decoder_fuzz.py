"""The frame decoder under the mutation fuzzer: it never raises, and every outcome is the contract's.

Complements ``tests/backend/test_codec.py`` (hand-written rejections, round trips, arbitrary bytes
and arbitrary MessagePack values): here the damage starts from real simulated payloads, so the
cases sit next to the valid ones, where a decoder is most likely to slip.
"""

from __future__ import annotations

import collections
import gc
import random
import tracemalloc

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backend.codec import Frame, RejectReason, Rejection, decode_frame
from estimator.vehicles import VEHICLE_CLASSES

from . import contract
from .mutations import ALL_MUTATIONS, Mutant, mutants, mutate
from .valid_frames import START_NS, simulated_payloads

NOW_NS = START_NS + 3600 * 1_000_000_000  # an hour after the runs started: they are in the past
SUITE_CASES = 2_000
MiB = 1024 * 1024
PEAK_BOUND = 16 * MiB  # tracemalloc peak, any number of cases


@pytest.fixture(scope="module")
def bases() -> tuple[bytes, ...]:
    """Valid payloads of both wire types and both leading ends."""
    return simulated_payloads("V1", seconds=8.0) + simulated_payloads("V2", seconds=8.0, dtype="i2", leading_end="B")


def decode(mutant: Mutant) -> Frame | Rejection:
    return contract.decode(mutant, NOW_NS)


def check(mutant: Mutant, result: Frame | Rejection) -> None:
    contract.check(mutant, result, NOW_NS)


def test_mutants_meet_the_contract(bases: tuple[bytes, ...]) -> None:
    outcomes: collections.Counter[str] = collections.Counter()
    checked: collections.Counter[str] = collections.Counter()
    for mutant in mutants(20261212, bases, SUITE_CASES, now_ns=NOW_NS):
        result = decode(mutant)
        check(mutant, result)
        outcomes[result.reason.value if isinstance(result, Rejection) else "frame"] += 1
        if mutant.expected is not None:
            checked[mutant.mutation] += 1
    assert sum(outcomes.values()) == SUITE_CASES
    # The cases reach every reason of the contract, and valid frames too (the boundary cases).
    assert set(outcomes) == {r.value for r in RejectReason} | {"frame"}, outcomes
    # Every single mutation ran with an expectation at least once (stacked ones have none).
    assert set(checked) >= set(ALL_MUTATIONS) - {"bit_flips", "header_bit_flips", "byte_insert", "byte_delete",
                                                 "byte_overwrite", "random_bytes", "any_field_any_value"}, checked


def test_mutants_are_deterministic_by_seed(bases: tuple[bytes, ...]) -> None:
    first = [m.payload for m in mutants(5, bases, 200, now_ns=NOW_NS)]
    assert first == [m.payload for m in mutants(5, bases, 200, now_ns=NOW_NS)]
    assert first != [m.payload for m in mutants(6, bases, 200, now_ns=NOW_NS)]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(ALL_MUTATIONS), seed=st.integers(0, 2**32 - 1), which=st.integers(0, 15))
def test_property_any_mutation_of_any_frame(bases: tuple[bytes, ...], name: str, seed: int, which: int) -> None:
    mutant = mutate(random.Random(seed), bases[which % len(bases)], name, NOW_NS)
    check(mutant, decode(mutant))


def test_bin_map_key_is_undecodable(bases: tuple[bytes, ...]) -> None:
    """A ``bin`` key next to its ``str`` twin would be a repeated key to a raw-bytes parser."""
    fields = msgpack.unpackb(bases[0], raw=False)
    packer = msgpack.Packer(use_bin_type=True)
    pairs = [*fields.items(), (b"seq", 99)]
    payload = packer.pack_map_header(len(pairs)) + b"".join(packer.pack(k) + packer.pack(v) for k, v in pairs)
    result = decode_frame(payload, key=None, vehicle_classes=VEHICLE_CLASSES, now_ns=NOW_NS)
    assert isinstance(result, Rejection) and result.reason is RejectReason.UNDECODABLE, result
    assert "not a str" in result.detail


def test_memory_stays_bounded_over_a_long_stream(bases: tuple[bytes, ...]) -> None:
    """A fixed bound holds for 500 cases and for 3 000, and no object outlives its case.

    The bound covers the largest single case (a 256 KiB payload, a 60 000-item array being
    generated), so it does not depend on the number of cases. What stays behind is counted in
    live objects after a collection, not in bytes: the interpreter's table of interned strings
    (MessagePack map keys are interned) grows in steps now and then, which is not a leak.
    """
    cases = mutants(77, bases, 3_000, now_ns=NOW_NS)
    tracemalloc.start()
    try:
        for _ in range(500):  # each case generated, decoded and dropped in turn
            decode(next(cases))
        peak_500 = tracemalloc.get_traced_memory()[1]
        gc.collect()
        objects_500 = len(gc.get_objects())
        for mutant in cases:
            decode(mutant)
        peak_3000 = tracemalloc.get_traced_memory()[1]
        del mutant
        gc.collect()
        objects_3000 = len(gc.get_objects())
    finally:
        tracemalloc.stop()
    assert peak_500 < PEAK_BOUND and peak_3000 < PEAK_BOUND, (peak_500, peak_3000)
    assert objects_3000 - objects_500 < 200, (objects_500, objects_3000)
