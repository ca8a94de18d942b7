"""Bad input, measured: the mutation fuzzer through the frame decoder and the live ingest path.

Run from the repository root: ``.venv/bin/python -m tests.bench.bench_fuzz`` (not a test: it
prints figures; ``--help`` for the sizes). Exits 1 if any exception escaped, any case broke the
contract (tests/fuzz/contract.py), a valid frame among the bad ones was not estimated exactly as
in a clean run, the ingest counters do not add up, or an API response was a 5xx or broke the schema.

1. decoder: ``--cases`` mutants (default 100 000) of simulated payloads (f4 end A, i2 end B),
   timed with ``time.perf_counter`` around the decode alone; outcomes by reason and by mutation.
2. decoder memory: the same cases again under ``tracemalloc`` — the peak after the first tenth
   and after all of them, and what stays allocated (a leak would grow with the number of cases).
3. ingest: ``--ingest-cases`` mutants (default 20 000) interleaved with three vehicles' valid
   frames, through the service assembled as ``adhesion serve`` does it, on an in-memory
   transport and a temporary SQLite file; once alone for reference. Twice, at a quarter and at
   the full size, under ``tracemalloc``, to show that the peak does not grow with the stream.
4. API: schemathesis, ``--api-cases`` valid and invalid requests per operation of the OpenAPI
   schema served by uvicorn on a loopback port (tests/fuzz/api_rig.py; ``/api/v1/live`` excluded).
"""

from __future__ import annotations

import argparse
import collections
import gc
import logging
import os
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

from schemathesis import __version__ as schemathesis_version

from backend.codec import Rejection
from tests.fuzz import contract
from tests.fuzz.api_rig import fuzz_api, running_api, seeded_database
from tests.fuzz.ingest_rig import StreamOutcome, fuzzed_stream, outcome_counts, run_stream
from tests.fuzz.mutations import mutants
from tests.fuzz.valid_frames import START_NS, simulated_payloads

NOW_NS = START_NS + 3600 * 1_000_000_000
MiB = 1024 * 1024


def _bases() -> tuple[bytes, ...]:
    return simulated_payloads("V1", seconds=8.0) + simulated_payloads("V2", seconds=8.0, dtype="i2", leading_end="B")


def bench_decoder(cases: int, seed: int) -> int:
    bases = _bases()
    outcomes: collections.Counter[str] = collections.Counter()
    by_mutation: collections.Counter[str] = collections.Counter()
    escaped: collections.Counter[str] = collections.Counter()
    broken: collections.Counter[str] = collections.Counter()
    decode_s = 0.0
    tenth = max(1, cases // 10)
    rss_start, peak_start = _rss_kib(), _peak_rss_kib()
    rss_tenth = peak_tenth = 0
    started = time.perf_counter()
    for i, mutant in enumerate(mutants(seed, bases, cases, now_ns=NOW_NS)):
        if i == tenth:
            rss_tenth, peak_tenth = _rss_kib(), _peak_rss_kib()
        by_mutation["stacked" if "+" in mutant.mutation else mutant.mutation] += 1
        t = time.perf_counter()
        try:
            result = contract.decode(mutant, NOW_NS)
        except Exception as exc:  # the one thing that must never happen
            escaped[f"{mutant.mutation}: {type(exc).__name__}: {exc}"[:160]] += 1
            continue
        finally:
            decode_s += time.perf_counter() - t
        outcomes[result.reason.value if isinstance(result, Rejection) else "frame"] += 1
        try:
            contract.check(mutant, result, NOW_NS)
        except AssertionError as exc:
            broken[str(exc)[:160]] += 1
    total_s = time.perf_counter() - started
    rss_end, peak_end = _rss_kib(), _peak_rss_kib()
    print(f"decoder: {cases} cases from {len(bases)} valid payloads, seed {seed}")
    print(f"  RSS {rss_start / 1024:.1f} MiB before, {rss_tenth / 1024:.1f} MiB after {tenth} cases, {rss_end / 1024:.1f} MiB "
          f"after {cases}; peak RSS {peak_start / 1024:.1f} → {peak_tenth / 1024:.1f} → {peak_end / 1024:.1f} MiB "
          f"(growth over the last 90 % of the cases: {(peak_end - peak_tenth) / 1024:.1f} MiB)")
    print(f"  decode alone {decode_s:.2f} s: {cases / decode_s:,.0f} cases/s; with generation and checks {total_s:.2f} s "
          f"({cases / total_s:,.0f} cases/s)")
    print("  outcomes: " + ", ".join(f"{k} {v}" for k, v in outcomes.most_common()))
    print(f"  mutations: {len(by_mutation)} kinds, " + ", ".join(f"{k} {v}" for k, v in sorted(by_mutation.items())))
    print(f"  escaped exceptions: {sum(escaped.values())}; contract violations: {sum(broken.values())}")
    for line, n in [*escaped.most_common(10), *broken.most_common(10)]:
        print(f"    {n} × {line}")
    return sum(escaped.values()) + sum(broken.values())


def _rss_kib() -> int:
    """Resident set size now [KiB] (Linux /proc)."""
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * (os.sysconf("SC_PAGE_SIZE") // 1024)


def _peak_rss_kib() -> int:
    """Peak resident set size of this process so far [KiB] (Linux: ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def bench_decoder_memory(cases: int, seed: int) -> int:
    bases = _bases()
    stream = mutants(seed, bases, cases, now_ns=NOW_NS)
    tenth = max(1, cases // 10)
    tracemalloc.start()
    try:
        for _ in range(tenth):
            contract.decode(next(stream), NOW_NS)
        peak_tenth = tracemalloc.get_traced_memory()[1]
        gc.collect()
        kept_tenth, objects_tenth = tracemalloc.get_traced_memory()[0], len(gc.get_objects())
        for mutant in stream:
            contract.decode(mutant, NOW_NS)
        del mutant
        peak_all = tracemalloc.get_traced_memory()[1]
        gc.collect()
        kept_all, objects_all = tracemalloc.get_traced_memory()[0], len(gc.get_objects())
    finally:
        tracemalloc.stop()
    print(f"decoder memory (tracemalloc, case generation included): peak {peak_tenth / MiB:.2f} MiB after {tenth} cases, "
          f"{peak_all / MiB:.2f} MiB after {cases}; still allocated after a collection {kept_tenth / 1024:.0f} KiB → "
          f"{kept_all / 1024:.0f} KiB, live objects {objects_tenth} → {objects_all}")
    return int(objects_all - objects_tenth > 1_000)


def _clean_vehicles() -> dict[str, tuple[bytes, ...]]:
    return {
        "V1": simulated_payloads("V1", seconds=40.0, mu=0.3, seed=7),
        "V2": simulated_payloads("V2", seconds=40.0, mu=0.06, seed=8, dtype="i2", leading_end="B"),
        "V3": simulated_payloads("V3", seconds=40.0, mu=0.15, seed=9),
    }


def _ingest_once(folder: Path, name: str, n_mutants: int, seed: int, reference: StreamOutcome) -> tuple[int, float, int]:
    clean = _clean_vehicles()
    sacrificial = simulated_payloads("F1", seconds=12.0, seed=11) + simulated_payloads("F1", seconds=6.0, seed=12, dtype="i2")
    stream, expected = fuzzed_stream(seed, list(clean.values()), sacrificial, n_mutants, NOW_NS)
    rss_before = _peak_rss_kib()
    tracemalloc.start()
    started = time.perf_counter()
    try:
        outcome = run_stream(f"sqlite:///{folder / name}", stream, NOW_NS)
        elapsed = time.perf_counter() - started
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    print(f"  peak RSS {rss_before / 1024:.1f} MiB before this stream, {_peak_rss_kib() / 1024:.1f} MiB after")
    m = outcome.metrics
    failed, dropped = outcome_counts(m)
    rejected = sum(m.rejected.values())
    problems = []
    identical = all(outcome.estimates.get(v) == reference.estimates.get(v) and outcome.passes.get(v) == reference.passes.get(v)
                    for v in clean)
    if not identical:
        problems.append("the clean vehicles' estimates or passes differ from the clean run")
    if m.frames_received != m.frames_accepted + m.frames_duplicate + m.frames_conflict + rejected + failed + dropped:
        problems.append("received != accepted + duplicate + conflict + rejected + failed + dropped")
    if (m.frames_accepted, m.frames_duplicate, m.frames_conflict) != (expected.accepted, expected.duplicate, expected.conflict):
        problems.append(f"outcomes {(m.frames_accepted, m.frames_duplicate, m.frames_conflict)} != predicted "
                        f"{(expected.accepted, expected.duplicate, expected.conflict)}")
    if {r: n for r, n in m.rejected.items() if n} != dict(expected.rejected):
        problems.append("rejections by reason differ from the decoder's prediction")
    valid = sum(len(p) for p in clean.values())
    accepted_valid = sum(outcome.vehicles.get(v, {}).get("accepted", 0) for v in clean)
    if accepted_valid != valid:
        problems.append(f"valid frames accepted {accepted_valid} != sent {valid}")
    print(f"ingest: {len(stream)} frames ({valid} valid of 3 clean vehicles, {len(stream) - valid} others: {n_mutants} mutants "
          f"generated, {expected.skipped_still_valid} still-valid mutants of clean frames not sent) in {elapsed:.1f} s "
          f"= {len(stream) / elapsed:,.0f} frames/s; tracemalloc peak {peak / MiB:.1f} MiB")
    print(f"  received {m.frames_received} = accepted {m.frames_accepted} + duplicate {m.frames_duplicate} + conflict "
          f"{m.frames_conflict} + rejected {rejected} + failed {failed} + dropped {dropped}; batch failures {m.batch_failures}")
    print("  rejected: " + ", ".join(f"{k} {v}" for k, v in m.rejected.most_common() if v))
    print(f"  clean vehicles: valid frames sent {valid}, accepted and estimated {accepted_valid}; "
          f"{sum(len(outcome.estimates.get(v, [])) for v in clean)} estimates "
          f"(clean run alone: {sum(len(reference.estimates.get(v, [])) for v in clean)}), "
          f"{sum(len(outcome.passes.get(v, [])) for v in clean)} passes, identical to the clean run: {identical}")
    for problem in problems:
        print(f"  PROBLEM: {problem}")
    return len(problems), peak, len(stream)


def bench_ingest(cases: int, seed: int) -> int:
    logging.getLogger("backend").setLevel(logging.ERROR)  # one warning per rejected frame otherwise
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        clean = _clean_vehicles()
        valid = [(f"adhesion/v1/fuzz/{v}/imu", p) for v, payloads in clean.items() for p in payloads]
        reference = run_stream(f"sqlite:///{folder / 'reference.db'}", valid, NOW_NS)
        small_problems, small_peak, _ = _ingest_once(folder, "quarter.db", max(1, cases // 4), seed, reference)
        problems, peak, _ = _ingest_once(folder, "full.db", cases, seed, reference)
    print(f"ingest memory: peak {small_peak / MiB:.1f} MiB at {cases // 4} mutants, {peak / MiB:.1f} MiB at {cases}")
    return small_problems + problems


def bench_api(cases_per_operation: int, seed: int) -> int:
    logging.getLogger("backend").setLevel(logging.ERROR)
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'api.db'}"
        passes = seeded_database(url)
        with running_api(url) as base:
            report = fuzz_api(base, cases_per_operation, seed=seed)
    print(f"openapi (schemathesis {schemathesis_version}, uvicorn on loopback, {passes} passes stored, "
          f"{cases_per_operation} cases per operation and mode): {report.summary()}")
    print("  requests per operation: " + ", ".join(f"{op} {n}" for op, n in report.requests.items()))
    for label, failure in report.failures.items():
        print(f"  FAILURE {label}: {failure[:600]}")
    return len(report.failures)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", type=int, default=100_000, help="mutants through the decoder (default 100 000; 0: skip)")
    parser.add_argument("--ingest-cases", type=int, default=20_000, help="mutants through the ingest path (default 20 000; 0: skip)")
    parser.add_argument("--api-cases", type=int, default=100,
                        help="schemathesis cases per API operation and generation mode (default 100; 0: skip)")
    parser.add_argument("--seed", type=int, default=20261212)
    args = parser.parse_args()
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")
    failures = 0
    if args.cases:
        failures += bench_decoder(args.cases, args.seed)
        failures += bench_decoder_memory(args.cases, args.seed)
    if args.ingest_cases:
        failures += bench_ingest(args.ingest_cases, args.seed)
    if args.api_cases:
        failures += bench_api(args.api_cases, args.seed)
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"result: {'FAIL' if failures else 'ok'} ({failures} problem(s))")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
