"""One vehicle's estimators, run together and fused: the per-vehicle state object.

Estimators have windows of different lengths, so the value each gives for a second refers to a
different time (its window's centre). Fused estimates are stamped at the centre of the longest
window; each other estimator contributes its value nearest that time.

Where μ changes inside a long window (a leaf patch's edge: 10 s at 200 km/h is 550 m, longer
than a 200 m scoring segment), the long-window value is a mix of both sides. By the time a second
is fused the shortest-window estimators have already seen the window's far end, so their fused
values over its two halves tell how large a change it straddles, and the long-window values are
trusted less by as much (:meth:`VehicleEstimators.contributions`; docs/estimators/fusion.md).
Where the shortest windows just before and just after the fused second differ significantly (a
step), the centred shortest windows are replaced by those of the side the second lies on
(:meth:`VehicleEstimators._one_sided`): at a patch edge a centred window holds up to half of
the other side.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, replace
from operator import attrgetter, itemgetter

from estimator.estimation.base import Estimator, Indication, SampleBlock
from estimator.estimation.calibration_set import CalibrationSet
from estimator.estimation.curvature import CurvatureTrack
from estimator.estimation.fusion import Contribution, FusedEstimate, fuse, sigma_of
from estimator.estimation.history import NearestHistory
from estimator.vehicles.params import VehicleParams

HISTORY = 24  # indications kept per estimator, seconds
#: Abstention reason of an estimator that needs a channel the sensor-health checks took out.
SENSOR_HEALTH = "sensor_health"
MATCH_TOLERANCE_S = 0.75
#: How many σ apart the two halves' fused ln μ must be to count as a step (a two-sided 2σ test).
STEP_SIGMAS = 2.0

EstimatorFactory = Callable[[VehicleParams, object], Estimator]
_TIME_OF = attrgetter("time_s")
_FIRST = itemgetter(0)


@dataclass(frozen=True, slots=True)
class EstimatorSpec:
    name: str
    factory: EstimatorFactory
    window_s: float


class VehicleEstimators:
    """All estimators of one vehicle; ``push`` a block, get the fused estimates it completes."""

    def __init__(self, vehicle: VehicleParams, calibration: CalibrationSet | None, specs: tuple[EstimatorSpec, ...]) -> None:
        if not specs:
            raise ValueError("a vehicle needs at least one estimator")
        self.vehicle = vehicle
        self.calibration = calibration
        self.calibration_id = calibration.calibration_id if calibration else "uncalibrated"
        tables = calibration.estimators if calibration else {}
        self._estimators = {s.name: s.factory(vehicle, tables[s.name].table if s.name in tables else None) for s in specs}
        self._calibration = {s.name: tables.get(s.name) for s in specs}
        self._lag = max(s.window_s for s in specs) / 2.0
        # nearest-in-time lookups by binary search (the same entry min() over them would pick)
        self._history: dict[str, NearestHistory[Indication]] = {s.name: NearestHistory(HISTORY, _TIME_OF) for s in specs}
        self._speeds: NearestHistory[tuple[float, float]] = NearestHistory(HISTORY, _FIRST)
        self._windows = {s.name: s.window_s for s in specs}
        self._shortest = min(self._windows.values())
        self._short = tuple(s.name for s in specs if s.window_s == self._shortest)
        self._curvature = CurvatureTrack(HISTORY)  # the curvature axis of the calibration
        self._first_t0: float | None = None
        self._next_s = math.inf
        # Each indication's calibrated contribution, by the indication's id (the entry holds the
        # indication, so the id stays its own). The fusion looks an indication up several times
        # (centred, and as a half or a side of later seconds); its correction does not change,
        # since the curvature under its window is complete once the indication exists.
        self._corrected: dict[int, tuple[Indication, Contribution]] = {}
        self._corrected_max = HISTORY * len(specs)
        # The shortest windows' fused (ln μ, σ) by absolute time, shared by the fused seconds that
        # ask for the same time (second t's right half is second t + 2h's left half).
        self._short_at: dict[float, tuple[float, float]] = {}
        #: Each estimator's indications from the latest push (calibration reads the statistics).
        self.latest: dict[str, list[Indication]] = {s.name: [] for s in specs}

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._estimators)

    def reset(self) -> None:
        for estimator in self._estimators.values():
            estimator.reset()
        for history in self._history.values():
            history.clear()
        self._speeds.clear()
        self._curvature.reset()
        self._corrected.clear()
        self._short_at.clear()
        self._first_t0 = None
        self._next_s = math.inf

    def push(self, block: SampleBlock, unusable: Collection[str] = frozenset()) -> list[FusedEstimate]:
        """Feed one block to every estimator; return the fused estimates it completes.

        Parameters
        ----------
        block : SampleBlock
            One frame's samples, travel order.
        unusable : collection of str
            Channels (travel order) the sensor-health checks declared unusable: they are taken
            out of the block, so every estimator that needs one abstains (reason
            ``"sensor_health"``) and restarts its windows, while the others, and the fusion of
            what remains, carry on.
        """
        block.forget()  # what its estimators share, computed for this vehicle's push only
        dropped = frozenset(unusable) & block.channels.keys()
        if dropped:
            block = SampleBlock(block.t0_s, block.rate_hz, block.speed_mps,
                                {name: values for name, values in block.channels.items() if name not in dropped})
        for name, estimator in self._estimators.items():
            indications = estimator.push(block)
            if dropped:
                indications = [replace(i, reason=SENSOR_HEALTH) if i.reason == "channels" else i for i in indications]
            self.latest[name] = indications
            self._history[name].extend(indications)
        if self._first_t0 is None:
            self._first_t0 = block.t0_s
            self._next_s = block.t0_s + self._lag  # first centre once the longest window is full
        end = block.t0_s + block.duration_s
        self._curvature.push(block)
        self._speeds.append((block.t0_s + block.duration_s / 2, block.speed_mps))
        # One fused estimate per second of data, whatever the frame length: every second of the
        # grid whose longest window has now been completed.
        fused = []
        while self._next_s <= end - self._lag + 1e-6:
            when = self._next_s
            centred, used = self._contributions(when, self._short_at)
            estimate = fuse(when, used)
            if used is not centred:  # each estimator's own value stays its centred window's
                estimate = replace(estimate, per_estimator={name: c.mu for name, c in centred.items()})
            fused.append(estimate)
            self._next_s += 1.0
        # times older than every half or side a coming fused second asks for
        oldest = self._next_s - self._lag
        for t in [t for t in self._short_at if t < oldest]:
            del self._short_at[t]
        return fused

    def speed_at(self, time_s: float) -> float:
        nearest = self._speeds.nearest(time_s)
        return math.nan if nearest is None else nearest[1]

    def contributions(self, when: float) -> dict[str, Contribution]:
        """Every estimator's contribution to the fused estimate at ``when`` [s] (centred windows).

        A window longer than the shortest straddles ``when ± (window − shortest) / 2``: the
        shortest-window estimators' fused values centred there cover its two halves. Where they
        differ by Δ in ln μ the window holds a change of about Δ, and its value can lie anywhere
        between the two sides: Δ is added in quadrature to its σ of ln μ (after the quality
        scaling). On uniform rail Δ is noise (median 0.15–0.25 on the accuracy report's test
        runs), at a leaf patch's edge up to ln(0.45 / 0.02) ≈ 3. Both halves are known when
        ``when`` is fused: the shortest windows' latest centre is ``when + (longest − shortest) / 2``.
        """
        return self._contributions(when, {})[0]

    def _contributions(self, when: float, short: dict[float, tuple[float, float]]
                       ) -> tuple[dict[str, Contribution], dict[str, Contribution]]:
        """(:meth:`contributions`, what is fused: the same, or one side's short windows at a step).

        ``short``: the shortest windows' fused (ln μ, σ) by absolute time, filled as they are
        needed. :meth:`push` keeps one across its fused seconds: when a second is fused the
        shortest windows' latest indication is at or after every time it asks for, so later
        indications cannot be nearer (and ties keep the earlier), and a cached time is what
        :meth:`_short_fused` would give again.
        """
        out = {name: self._contribution(name, when) for name in self._estimators}
        steps: dict[float, float] = {}  # by half-offset: windows of equal length share theirs
        for name, window in self._windows.items():
            contribution = out[name]
            if window <= self._shortest or contribution.quality <= 0 or not math.isfinite(contribution.mu):
                continue
            offset = 0.5 * (window - self._shortest)
            if offset not in steps:
                steps[offset] = abs(self._short_fused(when, offset, short)[0] - self._short_fused(when, -offset, short)[0])
            step = steps[offset]
            if step > 0:  # NaN (a half without a short-window value) leaves the σ as it is
                # sigma_ln / √quality is what fusion uses: widen that by the step
                widened = math.sqrt(contribution.sigma_ln**2 + min(contribution.quality, 1.0) * step * step)
                out[name] = Contribution(contribution.mu, contribution.quality, widened)
        return out, self._one_sided(when, out, short)

    def _one_sided(self, when: float, out: dict[str, Contribution], short: dict[float, tuple[float, float]]) -> dict[str, Contribution]:
        """At a step in μ, the shortest windows on the side of it ``when`` lies on, instead of the centred ones.

        The shortest windows centred at ``when ∓ h`` (h = half the shortest window) cover the
        ``shortest`` seconds just before and just after ``when``, and do not overlap. Where their
        fused ln μ differ by more than :data:`STEP_SIGMAS` of their combined σ, a step lies
        between them, and a window centred at ``when`` mixes both sides (at a patch edge, by
        up to half). The step is where the shortest windows' fused ln μ, second by second from
        ``when − h`` to ``when + h``, first crosses halfway between the two sides (linear between
        seconds): a window centred on a step holds as much of each side. ``when`` at or after it
        takes the after side's windows, before it the before side's; they describe the rail at
        ``when``, and replace the centred ones. On uniform rail (no significant step) nothing
        changes. Every second asked for is known when ``when`` is fused when the longest window
        is at least twice the shortest (the shortest windows' latest centre is then ``when + h``
        or later); otherwise the rule is off. docs/estimators/fusion.md, "One side of a step".
        """
        h = 0.5 * self._shortest
        if not self._shortest <= self._lag:
            return out
        (left, s_left), (right, s_right) = self._short_fused(when, -h, short), self._short_fused(when, h, short)
        if not (math.isfinite(left) and math.isfinite(right) and math.isfinite(s_left) and math.isfinite(s_right)):
            return out
        if (right - left) ** 2 <= STEP_SIGMAS**2 * (s_left**2 + s_right**2):
            return out
        step = _crossing(left, right, [(offset, self._short_fused(when, offset, short)[0]) for offset in _offsets(h)])
        side = when + h if step <= 0.0 else when - h
        return out | {name: self._contribution(name, side) for name in self._short}

    def _short_fused(self, when: float, offset: float, cache: dict[float, tuple[float, float]]) -> tuple[float, float]:
        """(ln μ, σ of ln μ) of the shortest-window estimators fused at ``when + offset`` (NaN: none)."""
        at = when + offset
        if at not in cache:
            estimate = fuse(at, {name: self._contribution(name, at) for name in self._short})
            cache[at] = (math.log(estimate.mu), sigma_of(estimate.confidence)) if estimate.mu > 0 else (math.nan, math.nan)
        return cache[at]

    def _contribution(self, name: str, when: float) -> Contribution:
        history = self._history[name]
        nearest = history.nearest(when)
        calibration = self._calibration[name]
        if calibration is None or nearest is None or abs(nearest.time_s - when) > MATCH_TOLERANCE_S or not math.isfinite(nearest.mu):
            return Contribution(math.nan, 0.0, math.nan)
        cached = self._corrected.get(id(nearest))
        if cached is not None and cached[0] is nearest:
            return cached[1]
        bias, sigma = calibration.correction(
            nearest.mu, self.curvature_at(nearest.time_s, self._windows[name]), nearest.speed_mps)
        contribution = Contribution(nearest.mu * math.exp(bias), nearest.quality, sigma)
        self._corrected[id(nearest)] = (nearest, contribution)
        if len(self._corrected) > self._corrected_max:  # the oldest entry: one the fusion has passed
            del self._corrected[next(iter(self._corrected))]
        return contribution

    def curvature_at(self, time_s: float, window_s: float) -> float:
        """|mean track curvature| the gyros measured over ``time_s ± window_s / 2`` [1/m] (0: within their bias dead band; NaN: no data)."""
        return self._curvature.mean_abs(time_s, window_s)

    def window_of(self, name: str) -> float:
        """The window of estimator ``name`` [s]."""
        return self._windows[name]

    def statistics_at(self, when: float) -> Mapping[str, Indication | None]:
        """Each estimator's indication nearest ``when`` (for calibration and diagnostics)."""
        out: dict[str, Indication | None] = {}
        for name, history in self._history.items():
            nearest = history.nearest(when)
            out[name] = nearest if nearest is not None and abs(nearest.time_s - when) <= MATCH_TOLERANCE_S else None
        return out


def _offsets(h: float) -> list[float]:
    """``−h, −h + 1, …, h`` [s]: the shortest windows' centres, one a second, around a fused second."""
    return [-h + k for k in range(int(round(2.0 * h)) + 1)]


def _crossing(left: float, right: float, values: list[tuple[float, float]]) -> float:
    """Where ``values`` ((offset, ln μ), the first at ``left``, the last at ``right``) first reach
    halfway from ``left`` to ``right``, linear between neighbours; NaN values are passed over."""
    half = 0.5 * (left + right)
    falling = right < left
    previous = values[0]
    for offset, value in values[1:]:
        if not math.isfinite(value):
            continue
        if (value <= half) if falling else (value >= half):
            o0, v0 = previous
            return o0 + (offset - o0) * (half - v0) / (value - v0) if value != v0 else offset
        previous = (offset, value)
    return values[-1][0]
