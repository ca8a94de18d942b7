"""Valid frames to start fuzzing from: a simulated run cut into frames by the project's own code.

The frames come from the same path as ``adhesion simulate`` (route → multibody simulation →
:func:`backend.simulate.frames.frames_from_run` → :func:`backend.codec.encode_frame`), so every
mutation starts from a payload a real on-board unit could have sent.
"""

from __future__ import annotations

import datetime as dt
import functools
from typing import Literal

from backend.calibration_runs import calibration_line
from backend.codec import Frame, encode_frame
from backend.simulate.frames import OnBoardUnit, frames_from_run
from backend.simulate.route import build_route
from estimator.simulation.run import RouteInput, RunSpec, simulate_run

FLEET = "fuzz"
START = dt.datetime(2026, 11, 2, 6, 30, tzinfo=dt.UTC)
START_NS = int(START.timestamp()) * 1_000_000_000


@functools.lru_cache(maxsize=8)
def simulated_frames(
    vehicle_id: str = "V1",
    *,
    seconds: float = 30.0,
    speed_kmh: float = 120.0,
    mu: float = 0.3,
    seed: int = 7,
    leading_end: Literal["A", "B"] = "A",
    dtype: Literal["f4", "i2"] = "f4",
    start_ns: int = START_NS,
) -> tuple[Frame, ...]:
    """One simulated mbv1 run on a straight line, as decoded-equivalent frames (one per second).

    Parameters
    ----------
    vehicle_id
        The on-board unit's vehicle id (fleet :data:`FLEET`).
    seconds
        Run length [s]; the run covers ``speed_kmh / 3.6 * seconds`` metres.
    speed_kmh
        Fixed target speed [km/h].
    mu
        Adhesion coefficient of the whole run [-].
    seed
        Simulator seed (track irregularity and sensor noise).
    leading_end, dtype
        Wire options of the unit (end B first; int16 samples).
    start_ns
        UTC time of the run's first sample [ns since the epoch].

    Returns
    -------
    tuple of Frame
        Frames in ``seq`` order, cached per argument set.
    """
    length_m = speed_kmh / 3.6 * seconds
    line = calibration_line(length_m + 600.0, line_id="FUZZ")
    route = build_route(line, 100.0, 100.0 + length_m)
    route_input = RouteInput(route.s_m, route.x_m, route.y_m, lambda s: speed_kmh / 3.6 + 0.0 * s)
    spec = RunSpec(vehicle_class="mbv1", length_m=route.length_m, speed_kmh=speed_kmh, mu_default=mu, seed=seed,
                   irregularity="high", sensor_grade="mems")
    run = simulate_run(spec, route_input)
    unit = OnBoardUnit(FLEET, vehicle_id, "mbv1", f"boot-{vehicle_id}-{seed}", leading_end=leading_end, dtype=dtype)
    return tuple(frames_from_run(run, route, unit, start_ns))


def simulated_payloads(vehicle_id: str = "V1", **options: object) -> tuple[bytes, ...]:
    """The wire payloads of :func:`simulated_frames` (same arguments)."""
    return tuple(encode_frame(frame) for frame in simulated_frames(vehicle_id, **options))  # type: ignore[arg-type]
