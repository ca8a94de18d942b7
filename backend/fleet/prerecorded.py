"""A cheap frame source for load tests: a few simulated runs, replayed by many vehicles.

Simulating a vehicle costs about as much as estimating it, so a load test whose fleet simulates
live measures the generator as much as the backend. Here a handful of runs (different lines,
classes and directions) are simulated once and cached on disk as recordings; each of N vehicles
then replays one of them from its own starting second, with its own identity (vehicle id,
boot id, seq), timestamps of now, its own GNSS bias and jitter, its own sensor gain and a
little extra sensor noise. Publishing a frame costs one multiply-add over its samples and one
MessagePack encoding, tens of microseconds, against milliseconds to estimate it.
"""

from __future__ import annotations

import hashlib
import os
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from zoneinfo import ZoneInfo

import msgpack
import numpy as np
import numpy.typing as npt

from backend.codec import frame_key
from backend.fleet.publisher import make_fleet
from backend.network.model import TrackLine
from backend.recording import iter_recording, write_recording
from estimator.sensors import CHANNELS

CACHE_VERSION = 1
TEMPLATES = 12  # runs simulated once: 12 lines, both classes, both directions
RUN_S = 240  # seconds per run: a replaying vehicle wraps round after this
NOISE_BANK = 32  # precomputed noise blocks per run (a fresh draw per frame would cost more)
EXTRA_NOISE = 0.02  # of each channel's rms
GAIN_SPREAD = 0.03  # ± sensor gain per vehicle
GNSS_BIAS_DEG = 2e-5  # ≈ 2 m, per vehicle
GNSS_JITTER_DEG = 1e-5  # ≈ 1 m, per frame
NS = 1_000_000_000
#: The load issue's 10 channels: what every indicator needs in either direction of travel
#: (wire-format.md, "Channels"): lateral acceleration on both bogies and both end wheelsets, yaw
#: rate on all four wheelsets and both bogies. The cached runs carry 14 (also ``c.ay``, ``c.wz``,
#: ``w2.ay``, ``w3.ay``).
INDICATOR_CHANNELS = ("w1.ay", "w4.ay", "b1.ay", "b2.ay", "w1.wz", "w2.wz", "w3.wz", "w4.wz", "b1.wz", "b2.wz")
#: How reports and help texts name the default, every channel of the cached runs (the simulator's).
ALL_CHANNELS_LABEL = f"all {len(CHANNELS)}"


def channel_list(text: str | None) -> tuple[str, ...] | None:
    """The ``--channels`` option: ``None`` (all), ``"indicators"`` (:data:`INDICATOR_CHANNELS`) or comma-separated names."""
    if text is None:
        return None
    if text.strip() == "indicators":
        return INDICATOR_CHANNELS
    names = tuple(dict.fromkeys(name.strip() for name in text.split(",")))
    if not names or "" in names:
        raise ValueError(f"--channels: {text!r} is not a comma-separated list of channel names")
    return names


def cache_dir() -> Path:
    """Where the simulated runs are kept between load tests."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "adhesion" / "prerecorded"


def _cache_key(lines: Sequence[TrackLine], templates: int, run_s: int, seed: int) -> str:
    text = repr((CACHE_VERSION, templates, run_s, seed, [(line.line_id, [(p.from_m, p.to_m) for p in line.parts]) for line in lines]))
    return hashlib.blake2b(text.encode(), digest_size=8).hexdigest()


def prerecord(lines: Sequence[TrackLine], zone: ZoneInfo, *, templates: int = TEMPLATES, run_s: int = RUN_S, seed: int = 7,
              directory: Path | None = None) -> list[Path]:
    """The cached runs (simulated now if missing); one recording file per run."""
    folder = (directory or cache_dir()) / _cache_key(lines, templates, run_s, seed)
    paths = [folder / f"run{i:02d}.msgpack" for i in range(templates)]
    if all(p.exists() for p in paths):
        return paths
    folder.mkdir(parents=True, exist_ok=True)
    start_ns = 1_800_000_000 * NS  # any time: replay rewrites it
    for path, vehicle in zip(paths, make_fleet(lines, templates, zone, fleet="template", seed=seed)):
        if path.exists():
            continue
        vehicle.ensure_ahead(start_ns, run_s * NS)
        frames = [f for f in vehicle.frames if f.t_end_ns <= start_ns + run_s * NS]
        partial = path.with_suffix(".partial")
        write_recording(partial, frames)
        partial.replace(path)  # a crash mid-write leaves no truncated run in the cache
    return paths


@dataclass
class _Run:
    """One cached run, decoded once: wire maps without data, and the samples as arrays."""

    maps: list[dict]
    samples: list[npt.NDArray[np.float32]]  # [n_channels, n_samples] per frame
    noise: npt.NDArray[np.float32]  # [NOISE_BANK, n_channels, n_samples]
    duration_ns: int

    @classmethod
    def load(cls, path: Path, rng: np.random.Generator, channels: Sequence[str] | None = None) -> _Run:
        """The run at ``path``; ``channels``: only these (in the recording's order), else all."""
        maps, samples = [], []
        for payload in iter_recording(path):
            m = msgpack.unpackb(payload, raw=False)
            n_channels = len(m["channels"])
            samples.append(np.frombuffer(m.pop("data"), dtype="<f4").reshape(n_channels, -1))
            maps.append(m)
        if not maps or any(m.get("dtype", "f4") != "f4" for m in maps):
            raise ValueError(f"{path}: not a float32 recording")
        rms = np.sqrt(np.mean(np.concatenate(samples, axis=1).astype(np.float64) ** 2, axis=1))
        shape = (NOISE_BANK, *samples[0].shape)
        noise = (rng.standard_normal(shape) * (EXTRA_NOISE * rms)[None, :, None]).astype(np.float32)
        if channels is not None:  # after the noise draws: the channels kept get what they get in the whole run
            names = maps[0]["channels"]
            missing = sorted(set(channels) - set(names))
            if missing:
                raise ValueError(f"{path}: the recording has no channel {', '.join(missing)}")
            kept = [i for i, name in enumerate(names) if name in channels]
            samples, noise = [rows[kept] for rows in samples], noise[:, kept]
            maps = [m | {"channels": [names[i] for i in kept]} for m in maps]
        t_first, t_last = maps[0]["t0_ns"], maps[-1]["t0_ns"]
        return cls(maps, samples, noise, t_last - t_first + NS)


@dataclass
class ReplayVehicle:
    """One vehicle replaying a run from its own second, as itself."""

    fleet: str
    vehicle_id: str
    run: _Run
    offset: int  # index of the run's frame this vehicle starts with
    phase_ns: int  # where in the second its frames end (vehicles do not tick together)
    gain: float
    gnss_bias: tuple[float, float]
    rng: np.random.Generator
    boot_id: str = field(default_factory=lambda: str(uuid.uuid4()))
    seq: int = 0
    odometer_m: float = 0.0
    next_t0_ns: int | None = None

    @property
    def key(self) -> str:
        return frame_key(self.fleet, self.vehicle_id)

    def due(self, now_ns: int) -> list[tuple[int, bytes]]:
        """(seq, payload) of each frame whose second has passed."""
        if self.next_t0_ns is None:
            # The first frame starts at the vehicle's phase in the current second.
            self.next_t0_ns = now_ns - now_ns % NS + self.phase_ns - NS
        out = []
        while self.next_t0_ns + NS <= now_ns:
            out.append((self.seq, self._payload(self.next_t0_ns)))
            self.next_t0_ns += NS
            self.seq += 1
        return out

    def _payload(self, t0_ns: int) -> bytes:
        index = (self.offset + self.seq) % len(self.run.maps)
        m = dict(self.run.maps[index])
        samples = self.run.samples[index] * np.float32(self.gain) + self.run.noise[int(self.rng.integers(NOISE_BANK))]
        m.update(
            fleet=self.fleet, vehicle_id=self.vehicle_id, boot_id=self.boot_id, seq=self.seq, t0_ns=t0_ns,
            data=samples.astype("<f4").tobytes(),
            lat=m["lat"] + self.gnss_bias[0] + GNSS_JITTER_DEG * float(self.rng.standard_normal()),
            lon=m["lon"] + self.gnss_bias[1] + GNSS_JITTER_DEG * float(self.rng.standard_normal()),
            odometer_m=self.odometer_m,
        )
        self.odometer_m += float(m["speed_mps"])  # 1 s frames
        return msgpack.packb(m, use_bin_type=True)


def replay_fleet(paths: Sequence[Path], count: int, *, fleet: str = "demo", seed: int = 1,
                 channels: Sequence[str] | None = None) -> list[ReplayVehicle]:
    """``count`` vehicles spread over the cached runs, each starting at its own second.

    ``channels``: the frames carry only these (e.g. :data:`INDICATOR_CHANNELS`); default all (:data:`ALL_CHANNELS_LABEL`).
    """
    rng = np.random.default_rng(seed)
    runs = [_Run.load(path, rng, channels) for path in paths]
    vehicles = []
    for i in range(count):
        run = runs[i % len(runs)]
        vehicles.append(ReplayVehicle(
            fleet=fleet, vehicle_id=f"sim{i + 1:04d}", run=run, offset=int(rng.integers(len(run.maps))),
            phase_ns=int(rng.integers(NS)), gain=float(1.0 + rng.uniform(-GAIN_SPREAD, GAIN_SPREAD)),
            gnss_bias=(float(rng.normal(0, GNSS_BIAS_DEG)), float(rng.normal(0, GNSS_BIAS_DEG))),
            rng=np.random.default_rng(seed * 1_000_003 + i),
        ))
    return vehicles
