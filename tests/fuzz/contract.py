"""What every decoded fuzz case must satisfy, shared by the suite and the benchmark."""

from __future__ import annotations

from backend.codec import Frame, RejectReason, Rejection, decode_frame, encode_frame
from estimator.vehicles import VEHICLE_CLASSES

from .mutations import Mutant


def decode(mutant: Mutant, now_ns: int) -> Frame | Rejection:
    """The production decoder on one case (the vehicle classes the service knows)."""
    return decode_frame(mutant.payload, key=mutant.key, vehicle_classes=VEHICLE_CLASSES, now_ns=now_ns)


def check(mutant: Mutant, result: object, now_ns: int) -> None:
    """The contract for one case; raises AssertionError naming the mutation.

    - the result is a Frame or a Rejection with a known reason and a one-line detail;
    - the decoder's last-resort handler (``decoder error: …``) was not needed;
    - the reason is one the mutation allows (when it has an expectation), or a frame came out
      where the mutation allows one;
    - whatever decodes re-encodes to the same frame.
    """
    assert isinstance(result, (Frame, Rejection)), (mutant.mutation, result)
    if isinstance(result, Rejection):
        assert isinstance(result.reason, RejectReason), mutant.mutation
        assert result.detail and "\n" not in result.detail, (mutant.mutation, result.detail)
        assert not result.detail.startswith("decoder error"), (mutant.mutation, result.detail)
        if mutant.expected is not None:
            assert result.reason in mutant.expected, (mutant.mutation, str(result), sorted(mutant.expected))
        return
    if mutant.expected is not None:
        assert not mutant.expected, (mutant.mutation, "decoded, expected", sorted(mutant.expected))
    again = decode_frame(encode_frame(result), key=mutant.key, vehicle_classes=VEHICLE_CLASSES, now_ns=now_ns)
    assert again == result, mutant.mutation
