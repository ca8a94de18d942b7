"""The ingest path's shortcuts give what the plain forms give: fleet medians, placement."""

from __future__ import annotations

import numpy as np

from backend.pipeline.placement import Placed, VehicleTrack
from backend.pipeline.sensor_health import FleetHealthReference, _median
from estimator.health import ChannelLevels


def test_median_is_numpys_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    for n in range(1, 120):
        values = np.round(rng.normal(0.0, 1.0, n), 1)
        values[rng.random(n) < 0.2] = -0.0
        assert np.float64(_median(values)).tobytes() == np.float64(np.median(values)).tobytes()


def test_fleet_reports_after_forget_start_again() -> None:
    fleet = FleetHealthReference(min_vehicles=1)
    names = ("b1.ay", "b2.ay")
    fleet.report("mbv1", ("f", "1"), ChannelLevels(names, np.array([0.1, np.nan]), np.array([0.2, 0.3])), 0.0)
    fleet.report("mbv1", ("f", "1"), ChannelLevels(names, np.array([np.nan, 0.4]), np.array([np.inf, 0.5])), 1.0)
    report = fleet._reports["mbv1"]["b1.ay"][("f", "1")]
    assert (report.time_s, report.offset, report.moving_std) == (1.0, 0.1, 0.2)  # NaN and inf keep the last valid value
    fleet.forget(("f", "1"))
    fleet.report("mbv1", ("f", "1"), ChannelLevels(names, np.array([np.nan, 0.4]), np.array([0.7, 0.5])), 2.0)
    report = fleet._reports["mbv1"]["b1.ay"][("f", "1")]
    assert report.time_s == 2.0 and np.isnan(report.offset) and report.moving_std == 0.7
    assert fleet.reference("mbv1", 2.0)["b2.ay"].offset == 0.4


def test_place_at_a_time_picks_the_first_of_equal_fix_times() -> None:
    track = VehicleTrack(None)
    for placed in (Placed(1.0, "L", 10.0, None), Placed(2.0, "L", 20.0, None), Placed(2.0, "M", 5.0, None), Placed(3.0, "L", 40.0, None)):
        track._fixes.append(placed)
    assert track.at(2.0) == Placed(2.0, "L", 20.0, None)
    assert track.at(2.5).chainage_m == 30.0
    assert track.at(10.0) == Placed(10.0, None, None, None)
