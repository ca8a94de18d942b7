"""``adhesion simulate``: one vehicle run on the imported network → recording + ground truth."""

from __future__ import annotations

import csv
import datetime as dt
import json
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from backend.codec import encode_frame
from backend.network.model import TrackLine
from backend.recording import write_recording
from backend.simulate.frames import OnBoardUnit, frames_from_run
from backend.simulate.line_speeds import speed_profile
from backend.simulate.mu_profile import MuPatch, mu_at
from backend.simulate.route import Route, build_route
from estimator.simulation.run import RouteInput, RunOutput, RunSpec, simulate_run
from estimator.vehicles.params import VehicleParams


@dataclass(frozen=True, slots=True)
class SimulationRequest:
    """Everything ``adhesion simulate`` was asked for."""

    vehicle_class: str
    line_id: str
    from_m: float
    to_m: float
    speed_kmh: float | None
    mu_default: float
    mu_patches: tuple[MuPatch, ...]
    seed: int
    irregularity: str
    sensor_grade: str
    slope_factor: float | None
    fleet: str
    vehicle_id: str
    leading_end: str
    dtype: str
    start: dt.datetime
    vehicle: VehicleParams | None = None  # the simulated vehicle's own parameters (None: the class's)
    #: The continuous low-adhesion slope rule (mu0/0.30)**p instead of a constant ``slope_factor``
    #: (exclusive with it); None: p = 1, the default mu0/0.30. See estimator/contact/polach.py.
    slope_exponent: float | None = None


@dataclass(frozen=True, slots=True)
class SimulationResult:
    recording: Path
    truth_csv: Path
    truth_json: Path
    states: Path | None
    frames: int
    duration_s: float


def truth_paths(out: Path) -> tuple[Path, Path, Path]:
    """``run.msgpack`` → ``run.truth.csv``, ``run.truth.json``, ``run.states.npz``."""
    stem = out.name.removesuffix(".gz").removesuffix(".msgpack")
    return out.with_name(f"{stem}.truth.csv"), out.with_name(f"{stem}.truth.json"), out.with_name(f"{stem}.states.npz")


def run_spec(request: SimulationRequest, route: Route) -> RunSpec:
    """The estimator-side description of the run, μ patches converted to route distance."""
    return RunSpec(
        vehicle_class=request.vehicle_class,
        length_m=route.length_m,
        speed_kmh=request.speed_kmh,
        mu_profile=_patches_in_route_distance(request.mu_patches, route),
        mu_default=request.mu_default,
        irregularity=request.irregularity,
        sensor_grade=request.sensor_grade,
        seed=request.seed,
        slope_factor=request.slope_factor,
        slope_exponent=request.slope_exponent,
        vehicle=request.vehicle,
    )


def _patches_in_route_distance(patches: tuple[MuPatch, ...], route: Route) -> tuple[np.ndarray, ...] | None:
    order = np.argsort(route.chainage_m)
    chainage, s = route.chainage_m[order], route.s_m[order]
    rows = []
    for patch in patches:
        lo, hi = max(patch.from_m, chainage[0]), min(patch.to_m, chainage[-1])
        if lo >= hi:
            continue  # not on this run
        a, b = np.interp([lo, hi], chainage, s)
        rows.append((min(a, b), max(a, b), patch.mu))
    if not rows:
        return None
    return tuple(np.array(column, dtype=np.float64) for column in zip(*rows))


def simulate_to_files(request: SimulationRequest, line: TrackLine, out: Path, save_states: bool = False) -> SimulationResult:
    """Simulate, then write the recording and its ground truth beside it."""
    route = build_route(line, request.from_m, request.to_m)
    speeds = speed_profile(line.line_id)
    route_input = RouteInput(route.s_m, route.x_m, route.y_m, lambda s: speeds.at(route.chainage_at(s)))
    run = simulate_run(run_spec(request, route), route_input)
    unit = OnBoardUnit(
        request.fleet, request.vehicle_id, request.vehicle_class, str(uuid.uuid5(uuid.NAMESPACE_URL, f"sim/{request.vehicle_id}/{request.seed}")),
        leading_end=request.leading_end, dtype=request.dtype,  # type: ignore[arg-type]
    )
    start_ns = int(request.start.timestamp()) * 1_000_000_000
    frames = list(frames_from_run(run, route, unit, start_ns))
    write_recording(out, (encode_frame(frame) for frame in frames))
    truth_csv, truth_json, states_path = truth_paths(out)
    _write_truth_csv(truth_csv, run, route, request, start_ns, len(frames))
    _write_truth_json(truth_json, request, route, run, unit, len(frames))
    if save_states:
        _write_states(states_path, run, route)
    return SimulationResult(out, truth_csv, truth_json, states_path if save_states else None, len(frames), len(frames) * 1.0)


def _write_truth_csv(path: Path, run: RunOutput, route: Route, request: SimulationRequest, start_ns: int, n_frames: int) -> None:
    per_frame = int(round(run.output_rate_hz))
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["time", "line_id", "chainage_m", "mu", "speed_mps", "mu_leading_wheelset"])
        for second in range(n_frames):
            middle = second * per_frame + per_frame // 2
            chainage = float(route.chainage_at(run.s_m[middle]))
            when = dt.datetime.fromtimestamp((start_ns / 1e9) + float(run.time_s[middle]), tz=dt.UTC)
            writer.writerow([
                when.isoformat(timespec="milliseconds").replace("+00:00", "Z"),
                route.line_id,
                f"{chainage:.2f}",
                f"{float(mu_at(request.mu_patches, [chainage], request.mu_default)[0]):.4f}",
                f"{float(np.mean(run.speed_mps[second * per_frame:(second + 1) * per_frame])):.3f}",
                f"{float(run.truth.mu[middle, 0]):.4f}",
            ])


def _write_truth_json(path: Path, request: SimulationRequest, route: Route, run: RunOutput, unit: OnBoardUnit, n_frames: int) -> None:
    document = {
        "line_id": route.line_id,
        "direction": route.direction,
        "from_m": request.from_m,
        "to_m": request.to_m,
        "vehicle_class": request.vehicle_class,
        "speed_kmh": request.speed_kmh,
        "mu_default": request.mu_default,
        "mu_profile": [asdict(p) for p in request.mu_patches],
        "seed": request.seed,
        "irregularity": request.irregularity,
        "sensor_grade": request.sensor_grade,
        "slope_factor": request.slope_factor,
        "slope_exponent": request.slope_exponent,
        "fleet": unit.fleet,
        "vehicle_id": unit.vehicle_id,
        "boot_id": unit.boot_id,
        "leading_end": unit.leading_end,
        "dtype": unit.dtype,
        "start": request.start.isoformat().replace("+00:00", "Z"),
        "frames": n_frames,
        "rate_hz": run.output_rate_hz,
        "route_length_m": route.length_m,
        "speed_mps": {"min": float(run.speed_mps.min()), "max": float(run.speed_mps.max()), "mean": float(run.speed_mps.mean())},
    }
    path.write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")


def _write_states(path: Path, run: RunOutput, route: Route) -> None:
    truth = run.truth
    np.savez_compressed(
        path,
        time_s=run.time_s,
        s_m=run.s_m,
        chainage_m=route.chainage_at(run.s_m),
        speed_mps=run.speed_mps,
        mu=truth.mu,
        lateral_creep_force_n=truth.lateral_creep_force_n,
        lateral_wheel_rail_force_n=truth.lateral_wheel_rail_force_n,
        yaw_creep_moment_nm=truth.yaw_creep_moment_nm,
        wheelset_bogie_yaw_rad=truth.wheelset_bogie_yaw_rad,
        wheelset_track_lateral_m=truth.wheelset_track_lateral_m,
        curvature_1pm=truth.curvature_1pm,
        cant_m=truth.cant_m,
        cant_deficiency_m=truth.cant_deficiency_m,
    )
