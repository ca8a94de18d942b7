"""``adhesion replay`` and ``adhesion calibrate``: the estimators offline."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sqlalchemy import Engine

from backend.calibrate import ManifestError, calibrate, read_manifest
from backend.cli.errors import CliError
from backend.core.config import Settings
from backend.network.files import read_network_file
from backend.network.matching import MapMatcher
from backend.pipeline.calibrations import CalibrationFileError, Calibrations, read_calibration
from backend.pipeline.estimators import production_specs
from backend.recording import RecordingError
from backend.cli.network_commands import require_migrated
from backend.ingest.sink import IngestSink
from backend.replay import replay, replay_to_store, terminal_progress
from backend.storage.segment_index import SegmentIndex
from backend.storage import migrate, network_store
from backend.storage.db import make_engine, session_factory


def register(commands: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    rep = commands.add_parser("replay", help="run the estimators offline on recordings, to a CSV of estimates")
    rep.add_argument("recordings", nargs="+", metavar="RECORDING", help=".msgpack or .msgpack.gz recordings")
    rep.add_argument("--out", required=True, metavar="ESTIMATES.csv")
    rep.add_argument("--calibration", action="append", default=[], metavar="FILE", help="calibration file (repeatable; replaces the shipped one for its vehicle class)")
    rep.add_argument("--network", default=None, metavar="FILE", help="network GeoJSON to place estimates on (default: the configured database's network)")
    rep.add_argument("--store", action="store_true", help="also store estimates, passes and rollups in the configured database, as live ingest does (frames stored before are dropped)")
    rep.set_defaults(handler=run_replay)

    cal = commands.add_parser("calibrate", help="fit the estimators' calibration from recordings at known μ")
    cal.add_argument("manifest", metavar="MANIFEST.json")
    cal.add_argument("--out", required=True, metavar="CALIBRATION.json")
    cal.set_defaults(handler=run_calibrate)


def _calibrations(settings: Settings, files: list[str]) -> Calibrations:
    try:
        return Calibrations.from_paths([*settings.calibration_paths, *(Path(f) for f in files)])
    except CalibrationFileError as exc:
        raise CliError(str(exc)) from None


def _matcher(settings: Settings, network_file: str | None) -> MapMatcher | None:
    if network_file is not None:
        return MapMatcher(read_network_file(network_file).lines, settings.map_match_max_offset_m)
    url = settings.database_url
    if url.startswith("sqlite") and not Path(url.split("///", 1)[-1]).is_file():
        return None  # no database here: do not create one as a side effect
    engine = make_engine(url)
    try:
        if migrate.current_revision(engine) != migrate.head_revision():
            return None
        with session_factory(engine)() as session:
            lines = network_store.load_lines(session)
    finally:
        engine.dispose()
    return MapMatcher(lines, settings.map_match_max_offset_m) if lines else None


def _sink(engine: Engine, settings: Settings, matcher: MapMatcher | None, calibrations: Calibrations) -> IngestSink:
    sessions = session_factory(engine)
    with sessions() as session:
        segments = SegmentIndex.load(session)
    return IngestSink(sessions, matcher=matcher, segments=segments, calibrations=calibrations, specs=production_specs(),
                      zone=settings.zone, low_threshold=settings.low_adhesion_threshold)


def run_replay(args: argparse.Namespace, settings: Settings) -> int:
    recordings = [Path(p) for p in args.recordings]
    for path in recordings:
        if not path.is_file():
            raise CliError(f"{path}: no such recording")
    out = Path(args.out)
    if not out.parent.is_dir():
        raise CliError(f"--out: no such folder {out.parent}")
    if out.is_dir():
        raise CliError(f"--out: {out} is a folder")
    calibrations = _calibrations(settings, args.calibration)
    matcher = _matcher(settings, args.network)
    partial = out.with_name(out.name + ".partial")
    engine = None
    try:
        with partial.open("w", newline="", encoding="utf-8") as handle:
            if args.store:
                engine = make_engine(settings.database_url)
                require_migrated(engine)
                sink = _sink(engine, settings, matcher, calibrations)
                summary = replay_to_store(recordings, handle, sink, [s.name for s in production_specs()], progress=terminal_progress())
            else:
                summary = replay(recordings, handle, specs=production_specs(), calibrations=calibrations, matcher=matcher,
                                 progress=terminal_progress())
    except RecordingError as exc:
        partial.unlink(missing_ok=True)
        raise CliError(str(exc)) from None
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    finally:
        if engine is not None:
            engine.dispose()
    if summary.frames == 0 and not summary.duplicates:
        partial.unlink(missing_ok=True)  # nothing was estimated: no empty CSV under the real name either
        raise CliError(f"no valid frame in the recordings{_rejected_note(summary.rejected)}")
    partial.replace(out)  # a failed replay never leaves a half-written CSV under the real name
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    rejected = ", ".join(f"{reason} {count}" for reason, count in sorted(summary.rejected.items()))
    print(
        f"{out}: {summary.estimates} estimates ({summary.located} placed) from {summary.frames} frames of "
        f"{summary.vehicles} vehicles; rejected: {sum(summary.rejected.values())}{f' ({rejected})' if rejected else ''}; "
        f"missing frames: {summary.missing}; window restarts: {summary.restarts}"
        + (f"; stored: {summary.stored_passes} passes, {summary.duplicates} frames already stored" if args.store else "")
    )
    if matcher is None:
        print("adhesion: warning: no network (give --network or import one): estimates are not placed", file=sys.stderr)
    return 0


def _rejected_note(rejected: dict[str, int]) -> str:
    """`` (rejected: undecodable 3, …)``, or nothing."""
    return f" (rejected: {', '.join(f'{r} {n}' for r, n in sorted(rejected.items()))})" if rejected else ""


def run_calibrate(args: argparse.Namespace, settings: Settings) -> int:
    try:
        manifest = read_manifest(args.manifest)
        result = calibrate(manifest, production_specs(), source=f"adhesion calibrate {Path(args.manifest).name}")
    except (ManifestError, RecordingError) as exc:
        raise CliError(str(exc)) from None
    out = Path(args.out)
    if not out.parent.is_dir():
        raise CliError(f"--out: no such folder {out.parent}")
    out.write_text(json.dumps(result.to_json(), indent=1) + "\n", encoding="utf-8")
    read_calibration(out)  # what was written reads back
    for note in result.notes:
        print(f"adhesion: warning: {note}", file=sys.stderr)
    print(f"{out}: calibration {result.calibration_id} for {manifest.vehicle_class}: {', '.join(sorted(result.estimators))}")
    return 0
