"""Process settings of an ingest process: the garbage collector's thresholds, reported on /metrics."""

import gc
from collections.abc import Iterator

import pytest

from backend.ingest.metrics import IngestMetrics
from backend.ingest.runtime import YOUNG_COLLECTION_AFTER, collect_garbage_less_often


@pytest.fixture
def thresholds() -> Iterator[tuple[int, int, int]]:
    before = gc.get_threshold()
    try:
        yield before
    finally:
        gc.set_threshold(*before)


def _sample(text: str, name: str, generation: int) -> int:
    prefix = f'{name}{{generation="{generation}"}} '
    return int(next(line[len(prefix):] for line in text.splitlines() if line.startswith(prefix)))


def test_only_the_young_generation_waits_longer(thresholds: tuple[int, int, int]) -> None:
    gc.set_threshold(700, 11, 12)
    assert collect_garbage_less_often() == (700, 11, 12)
    assert gc.get_threshold() == (YOUNG_COLLECTION_AFTER, 11, 12)
    assert YOUNG_COLLECTION_AFTER > 700  # less often than Python's default


def test_metrics_report_the_thresholds_and_count_the_collections(thresholds: tuple[int, int, int]) -> None:
    collect_garbage_less_often(12_345)
    metrics = IngestMetrics()
    before = metrics.prometheus()
    assert [_sample(before, "adhesion_gc_threshold", g) for g in range(3)] == list(gc.get_threshold())
    assert _sample(before, "adhesion_gc_threshold", 0) == 12_345
    gc.collect()  # a full collection counts in every generation's total
    after = metrics.prometheus()
    assert _sample(after, "adhesion_gc_collections_total", 2) == _sample(before, "adhesion_gc_collections_total", 2) + 1
