"""The estimators' accuracy on a held-out simulated test set, scored as interfaces.md §4 defines.

    .venv/bin/python docs/estimators/accuracy_report.py [--runs 32] [--jobs 2] [--classes mbv1 mk3-bt10] [--straight-calibration]

For each vehicle class and each setting of the simulator's unpublished low-adhesion creep-slope
assumption, the estimators are calibrated on that setting's own calibration runs (straight and
curved, R 5, 3.5 and 2 km; ``--straight-calibration``: straight runs only, close to the report
before the calibration had a curvature axis, docs/estimators/curvature.md), then scored on
test runs they never saw: other seeds (track and sensor noise), vehicles with ±10 % parameter
mismatch against the estimators' model, speeds 60–200 km/h, gentle curves, leading end A or B,
float32 or int16 payloads, dry rail with wet stretches and leaf patches. Every run goes through
the same path as the service: recording → codec → per-vehicle estimators → fusion → placement.
Writes docs/estimators/accuracy.md and docs/img/accuracy_*.png. ``--jobs N`` scores N (class,
setting) columns at a time, each in its own process, on the same test runs whatever N. A column's
figures can move by a pass with what its process ran before (docs/estimators/fusion.md, "A test
set four times larger").

32 test runs per column by default (199–217 low passes: the standard error of a recall near 0.9
is then 0.02; with the 8 runs used until 2026-12-21 it was 0.04, as large as the margins the
report was read for).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import datetime as dt
import io
import json
import math
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from backend.calibrate import calibrate, read_manifest  # noqa: E402
from backend.calibration_runs import DEFAULT_CURVATURES_1PM, simulate_calibration_runs  # noqa: E402
from backend.network.geodesy import cumulative_length_m, destination  # noqa: E402
from backend.network.matching import MapMatcher  # noqa: E402
from backend.network.model import LinePart, TrackLine  # noqa: E402
from backend.pipeline.calibrations import Calibrations  # noqa: E402
from backend.pipeline.estimators import baseline_spec, production_specs  # noqa: E402
from backend.pipeline.vehicle_stream import EstimateRecord  # noqa: E402
from backend.replay import replay  # noqa: E402
from backend.simulate.mu_profile import MuPatch, mu_at  # noqa: E402
from backend.simulate.recorder import SimulationRequest, simulate_to_files  # noqa: E402
from estimator.evaluation.scoring import RunEstimates, RunTruth, Score, combine, score_run  # noqa: E402
from estimator.vehicles import VEHICLE_CLASSES  # noqa: E402
from estimator.vehicles.mismatch import mismatched  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
#: label → (tag, slope_factor, slope_exponent, first test seed) of each setting of the simulator's
#: low-adhesion creep-slope assumption (estimator/contact/polach.py). The flat "mild" one is
#: discontinuous at wet rail (1 × wet at μ0 0.30, 0.5 × wet just below); the continuous one is
#: (μ0/0.30)^0.5 and runs on the same test runs (seeds, lines, patches, vehicles) as the flat one,
#: so the two differ only in the slope rule.
SLOPE_SETTINGS = {
    "default (slope ∝ μ0/0.30)": ("default", None, None, 5000),
    "mild (slope 0.5 × wet)": ("mild", 0.5, None, 5100),
    "mild, continuous (slope = √(μ0/0.30) × wet)": ("sqrt", None, 0.5, 5100),
}


@dataclass(frozen=True)
class TestRun:
    request: SimulationRequest
    line: TrackLine
    patches: tuple[MuPatch, ...]


def curvy_line(rng: np.random.Generator, length_m: float, line_id: str) -> TrackLine:
    """Straights and gentle curves (R 2–5 km), a vertex every 25 m."""
    heading, points, travelled = float(rng.uniform(0, 360)), [(-1.0, 52.0)], 0.0
    while travelled < length_m:
        piece = float(rng.uniform(600.0, 1500.0))
        curvature = 0.0 if rng.random() < 0.5 else float(rng.choice([-1, 1]) / rng.uniform(2000.0, 5000.0))
        for _ in range(int(piece / 25.0)):
            heading += np.degrees(25.0 * curvature)
            points.append(destination(*points[-1], heading, 25.0))
            travelled += 25.0
    lon, lat = np.array([p[0] for p in points]), np.array([p[1] for p in points])
    return TrackLine(line_id, line_id, (LinePart(lon, lat, cumulative_length_m(lon, lat)),))


def test_runs(vehicle_class: str, slope: float | None, count: int, seed0: int,
              slope_exponent: float | None = None) -> list[TestRun]:
    runs = []
    for k in range(count):
        rng = np.random.default_rng(seed0 + k)
        length = float(rng.uniform(4000.0, 6000.0))
        line = curvy_line(rng, length + 500.0, f"T{k}")
        background = float(rng.uniform(0.2, 0.45))
        patches, cursor = [], 600.0
        while cursor < length - 700.0:
            size = float(rng.uniform(400.0, 900.0))
            mu = float(rng.choice([0.02, 0.03, 0.04, 0.05, 0.06, 0.07, 0.08, 0.12]))  # 0.12: a wet stretch
            patches.append(MuPatch(cursor, min(cursor + size, length - 100.0), mu))
            cursor += size + float(rng.uniform(600.0, 1400.0))
        request = SimulationRequest(
            vehicle_class=vehicle_class, line_id=line.line_id, from_m=50.0, to_m=50.0 + length,
            speed_kmh=float(rng.uniform(60.0, 200.0)), mu_default=background, mu_patches=tuple(patches),
            seed=seed0 + k, irregularity=str(rng.choice(["low", "high"])), sensor_grade="mems", slope_factor=slope,
            slope_exponent=slope_exponent, fleet="test", vehicle_id=f"{vehicle_class}-t{k}", leading_end=str(rng.choice(["A", "B"])),
            dtype=str(rng.choice(["f4", "i2"])), start=dt.datetime(2026, 11, 2, 6, 0, tzinfo=dt.UTC),
            vehicle=mismatched(VEHICLE_CLASSES[vehicle_class], rng, 0.10),
        )
        runs.append(TestRun(request, line, tuple(patches)))
    return runs


def low_ranges(patches: tuple[MuPatch, ...]) -> tuple[tuple[float, float], ...]:
    return tuple((p.from_m, p.to_m) for p in patches if p.mu < 0.09)


def score_records(run: TestRun, records: list[EstimateRecord], truth_csv: Path, field: str | None) -> Score:
    with truth_csv.open() as handle:
        rows = list(csv.DictReader(handle))
    start = dt.datetime.fromisoformat(rows[0]["time"].replace("Z", "+00:00")).timestamp()
    truth = RunTruth(
        np.array([dt.datetime.fromisoformat(r["time"].replace("Z", "+00:00")).timestamp() - start for r in rows]),
        np.array([float(r["chainage_m"]) for r in rows]),
        lambda c: mu_at(run.patches, c, run.request.mu_default),
        VEHICLE_CLASSES[run.request.vehicle_class].bogie_centre_semi_spacing + VEHICLE_CLASSES[run.request.vehicle_class].bogie_semi_wheelbase,
        low_ranges(run.patches),
    )
    mu = np.array([(r.mu if field is None else r.per_estimator.get(field, math.nan)) for r in records], dtype=float)
    estimates = RunEstimates(
        np.array([r.time_ns / 1e9 - start for r in records]),
        np.array([r.chainage_m if r.chainage_m is not None else math.nan for r in records], dtype=float),
        mu,
    )
    return score_run(truth, estimates)


def evaluate(vehicle_class: str, slope: float | None, n_runs: int, work: Path,
             curvatures_1pm: tuple[float, ...] = DEFAULT_CURVATURES_1PM, slope_exponent: float | None = None,
             seed0: int | None = None) -> tuple[dict[str, Score], list]:
    specs = production_specs()
    manifest = simulate_calibration_runs(vehicle_class, work / "cal", slope_factor=slope, slope_exponent=slope_exponent,
                                         duration_s=40.0, speeds_kmh=(60.0, 100.0, 140.0, 180.0, 200.0),
                                         curvatures_1pm=curvatures_1pm)
    calibration = calibrate(read_manifest(manifest), (*specs, baseline_spec()), source="accuracy report")
    calibrations = Calibrations([calibration])
    scores: dict[str, list[Score]] = {}
    traces = []
    seed0 = 5000 + 100 * (slope is not None) if seed0 is None else seed0
    for run in test_runs(vehicle_class, slope, n_runs, seed0=seed0, slope_exponent=slope_exponent):
        out = work / f"{run.request.vehicle_id}.msgpack"
        result = simulate_to_files(run.request, run.line, out)
        matcher = MapMatcher([run.line])
        fused: list[EstimateRecord] = []
        replay([out], io.StringIO(), specs=specs, calibrations=calibrations, matcher=matcher, on_record=fused.append)
        base: list[EstimateRecord] = []
        replay([out], io.StringIO(), specs=(baseline_spec(),), calibrations=calibrations, matcher=matcher, on_record=base.append)
        for name in ["fused", *(s.name for s in specs)]:
            scores.setdefault(name, []).append(score_records(run, fused, result.truth_csv, None if name == "fused" else name))
        scores.setdefault("baseline", []).append(score_records(run, base, result.truth_csv, None))
        traces.append((run, fused, result.truth_csv))
    return {name: combine(s) for name, s in scores.items()}, traces


def score_column(vehicle_class: str, slope: float | None, exponent: float | None, seed0: int, n_runs: int,
                 curvatures: tuple[float, ...]) -> tuple[dict[str, Score], TestRun, list[EstimateRecord]]:
    """One (class, setting) column: its scores, and its first test run with the fused records (for the plot)."""
    with tempfile.TemporaryDirectory() as tmp:
        scores, traces = evaluate(vehicle_class, slope, n_runs, Path(tmp), curvatures, slope_exponent=exponent, seed0=seed0)
    run, records, _ = traces[0]
    # (the plot needs none of the mismatched vehicle's parameters, which do not pickle)
    return scores, replace(run, request=replace(run.request, vehicle=None)), records


def plot_trace(run: TestRun, records: list[EstimateRecord], path: Path, title: str) -> None:
    c = np.array([r.chainage_m for r in records if r.chainage_m is not None])
    fig, ax = plt.subplots(figsize=(10, 3.6))
    grid = np.linspace(run.request.from_m, run.request.to_m, 2000)
    ax.plot(grid, mu_at(run.patches, grid, run.request.mu_default), "k-", lw=2, label="true μ")
    for name, style in (("model", "."), ("direct", "."), ("mm", "."), ("lateral_force", "."), ("yaw_correlation", ".")):
        values = np.array([r.per_estimator.get(name, math.nan) for r in records if r.chainage_m is not None])
        ax.plot(c, values, style, ms=3, alpha=0.6, label=name)
    ax.plot(c, [r.mu for r in records if r.chainage_m is not None], "r-", lw=1.5, label="fused")
    ax.axhline(0.09, color="grey", ls="--", lw=1)
    ax.set_yscale("log")
    ax.set_ylim(0.01, 1.0)
    ax.set_xlabel("chainage [m]")
    ax.set_ylabel("μ")
    ax.set_title(title)
    ax.legend(ncol=4, fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(scores: dict[str, Score]) -> list[str]:
    lines = ["| estimator | passes scored | recall (μ<0.09) | false alarms (dry) | precision | band accuracy | median abs(ln μ error) | patches detected | median delay [s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name in ["fused", "model", "direct", "mm", "lateral_force", "yaw_correlation", "baseline"]:
        if name not in scores:
            continue
        s = scores[name].summary()
        lines.append(
            f"| {name} | {len(scores[name]._scored())} / {int(s['passes'])} | {s['recall']:.2f} | {s['false_alarm_rate']:.3f} | "
            f"{s['precision']:.2f} | {s['band_accuracy']:.2f} | {s['median_log_error']:.2f} | "
            f"{int(s['patches_detected'])} / {int(s['patches'])} | {s['median_delay_s']:.1f} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description="estimator accuracy report")
    parser.add_argument("--runs", type=int, default=32, help="test runs per vehicle class and slope setting")
    parser.add_argument("--jobs", type=int, default=1, help="columns (class, setting) scored at once, one process each")
    parser.add_argument("--classes", nargs="+", default=["mbv1", "mk3-bt10"])
    parser.add_argument("--straight-calibration", action="store_true",
                        help="calibrate on straight runs only (the report before the curvature axis)")
    parser.add_argument("--settings", nargs="+", choices=[tag for tag, *_ in SLOPE_SETTINGS.values()],
                        default=[tag for tag, *_ in SLOPE_SETTINGS.values()],
                        help="slope settings to run (default: all; a subset should go with --out elsewhere)")
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "estimators" / "accuracy.md",
                        help="where to write the report (its .json beside it); images go to docs/img only by default")
    args = parser.parse_args()
    curvatures = (0.0,) if args.straight_calibration else DEFAULT_CURVATURES_1PM
    started = time.perf_counter()
    out = ["# Estimator accuracy on a held-out simulated test set", "",
           f"Generated by `docs/estimators/accuracy_report.py --runs {args.runs}"
           f"{' --straight-calibration' if args.straight_calibration else ''}` on {dt.date.today().isoformat()}; "
           "scoring as interfaces.md §4 (passes through 200 m segments; low = μ < 0.09; dry = μ ≥ 0.15).", "",
           "Test runs: unseen seeds, vehicles with ±10 % parameter mismatch, 60–200 km/h, gentle curves (R 2–5 km), "
           "leading end A or B, f4 or i2 payloads, MEMS sensors, low or high track disturbance, dry background "
           "0.2–0.45 with leaf patches (μ 0.02–0.08) and wet stretches (0.12). Each slope setting has its own calibration runs"
           + (", on straight track only." if args.straight_calibration else
              ", on straight track and on curves of R 5, 3.5 and 2 km (the calibration's curvature axis: [curvature.md](curvature.md))."),
           "",
           "How the fused value is weighted, what was tried, and why the mild setting's false alarms are physics: "
           "[fusion.md](fusion.md).", ""]
    if set(args.settings) != {tag for tag, *_ in SLOPE_SETTINGS.values()}:
        out += [f"Slope settings run: {', '.join(args.settings)} (of {len(SLOPE_SETTINGS)}).", ""]
    summary_json = {}
    columns = [(vehicle_class, label, tag_name, slope, exponent, seed0)
               for vehicle_class in args.classes
               for label, (tag_name, slope, exponent, seed0) in SLOPE_SETTINGS.items() if tag_name in args.settings]
    with concurrent.futures.ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(score_column, vehicle_class, slope, exponent, seed0, args.runs, curvatures)
                   for vehicle_class, _, _, slope, exponent, seed0 in columns]
        for (vehicle_class, label, tag_name, *_), future in zip(columns, futures, strict=True):  # in the report's order
            try:
                scores, run, records = future.result()
            except BaseException:
                pool.shutdown(cancel_futures=True)  # a failed column: do not wait for the queued ones
                raise
            fused = scores["fused"]
            out += [f"## {vehicle_class}, low-adhesion slope assumption: {label}", "", *table(scores), "",
                    f"Fused: {fused.low_passes} low and {fused.dry_passes} dry passes scored; the recall's binomial "
                    f"standard error is {fused.recall_standard_error:.3f} (a lower bound: passes of one patch are not independent).", ""]
            print("\n".join(out[-len(scores) - 5:]), flush=True)
            summary_json[f"{vehicle_class} / {label}"] = {k: v.summary() for k, v in scores.items()}
            tag = f"{vehicle_class}_{tag_name}"
            default_out = args.out == ROOT / "docs" / "estimators" / "accuracy.md"
            image = (ROOT / "docs" / "img" if default_out else args.out.parent) / f"accuracy_{tag}.png"
            plot_trace(run, records, image, f"{vehicle_class}, {label}: {run.request.speed_kmh:.0f} km/h, end {run.request.leading_end}, {run.request.dtype}")
            out += [f"![estimated vs true μ along one test run]({Path('..') / 'img' / image.name if default_out else image.name})", ""]
            print(f"{vehicle_class} / {label}: done at {time.perf_counter() - started:.0f} s", flush=True)
    args.out.write_text("\n".join(out) + "\n", encoding="utf-8")
    args.out.with_suffix(".json").write_text(json.dumps(summary_json, indent=1) + "\n", encoding="utf-8")
    print(f"wrote {args.out} in {time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
