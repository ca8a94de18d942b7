"""Where the accounting cannot close yet: a rejected frame that carries its seq also counts as missing.

A frame rejected for its content (NaN samples, say) but with a readable boot and seq is counted
in ``frames_rejected``, yet it is not in the ledger nor in its boot's ``frames_seen``, so the seq
gap it leaves is counted in ``frames_missing`` too: published = stored + rejected + missing
over-counts by one per such frame. The fault tests therefore inject only rejections without an
identity. The fix belongs to the boot accounting (a per-boot count of rejected seqs, or ledger
rows with an outcome), i.e. to the storage schema.
"""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest
from sqlalchemy import select

from backend.codec import Frame, Rejection, decode_frame, encode_frame, frame_key
from backend.storage.models import Vehicle
from estimator.vehicles import VEHICLE_CLASSES

from ..backend.ingest.conftest import sink_on
from ..backend.ingest.test_live_ingest import frame


@pytest.mark.xfail(strict=True, reason="design gap: a rejected frame with a readable seq is counted both rejected and missing "
                                       "(the boot accounting does not know rejected seqs; a schema change)")
def test_a_rejected_frame_with_a_seq_is_not_also_counted_missing(sqlite_url: str) -> None:
    wire = msgpack.unpackb(encode_frame(frame(2)), raw=False)
    samples = np.frombuffer(wire["data"], dtype="<f4").copy()
    samples[0] = np.nan  # the encoder refuses this; a faulty unit may still send it
    payload = msgpack.packb({**wire, "data": samples.tobytes()}, use_bin_type=True)
    rejection = decode_frame(payload, key=frame_key("chiltern", "168001"), vehicle_classes=VEHICLE_CLASSES, now_ns=time.time_ns())
    assert isinstance(rejection, Rejection) and rejection.seq == 2
    good: list[Frame] = [frame(s) for s in (0, 1, 3, 4)]
    for sink, sessions in sink_on(sqlite_url):
        sink.process(good, [rejection])
        with sessions() as session:
            vehicle = session.scalars(select(Vehicle)).one()
        published = 5
        assert (vehicle.frames_accepted, vehicle.frames_rejected) == (4, 1)
        assert vehicle.frames_accepted + vehicle.frames_rejected + vehicle.frames_missing == published
