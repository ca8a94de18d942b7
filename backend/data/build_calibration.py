"""Regenerate the calibration files the project ships (backend/data/calibration/<class>.json).

    .venv/bin/python -m backend.data.build_calibration [--classes mbv1 mk3-bt10] [--seeds 101 102]

Simulates runs at known μ across the speed range, on straight track and on curves of R 5, 3.5
and 2 km (the calibration's curvature axis, docs/estimators/curvature.md), with the project's own
simulator (default sensor grade MEMS, high- and low-disturbance track, default low-adhesion slope
assumption), then fits every estimator exactly as ``adhesion calibrate`` does.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from backend.calibrate import calibrate, read_manifest
from backend.calibration_runs import simulate_calibration_runs
from backend.pipeline.estimators import baseline_spec, production_specs

OUT = Path(__file__).resolve().parent / "calibration"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--classes", nargs="+", default=["mbv1", "mk3-bt10"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[101, 102])
    parser.add_argument("--duration", type=float, default=60.0)
    args = parser.parse_args()
    OUT.mkdir(exist_ok=True)
    for vehicle_class in args.classes:
        started = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            manifest = simulate_calibration_runs(vehicle_class, Path(tmp), seeds=args.seeds, duration_s=args.duration)
            result = calibrate(read_manifest(manifest), (*production_specs(), baseline_spec()),
                               source=f"backend/data/build_calibration.py: simulated, seeds {args.seeds}, {args.duration:.0f} s runs")
        path = OUT / f"{vehicle_class}.json"
        path.write_text(json.dumps(result.to_json(), indent=1) + "\n", encoding="utf-8")
        print(f"{path}: {result.calibration_id} ({', '.join(sorted(result.estimators))}) in {time.perf_counter() - started:.0f} s")
        for note in result.notes:
            print(f"  {note}")


if __name__ == "__main__":
    main()
