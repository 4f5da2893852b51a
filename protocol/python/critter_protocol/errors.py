"""The protocol's exception types. No other exception escapes critter_protocol."""

from __future__ import annotations


class ProtocolError(Exception):
    """Base of every error critter_protocol raises."""


class EncodeError(ProtocolError):
    """A value cannot be encoded: out of range for its field, or too large for a frame."""


class FrameError(ProtocolError):
    """Bytes between two 0x00 delimiters are not a valid frame."""


class GarbageError(FrameError):
    """Not valid COBS: line noise, or the two ends use different framings."""


class TruncatedError(FrameError):
    """Too short to hold version and CRC, or its fields end early: the frame was cut off."""


class BadCrcError(FrameError):
    """The CRC does not match the bytes: they were corrupted on the link."""

    def __init__(self, received: int, computed: int) -> None:
        super().__init__(
            f"frame CRC {received:#010x} does not match its bytes ({computed:#010x}): "
            "corrupted on the link"
        )
        self.received = received
        self.computed = computed


class WrongVersionError(FrameError):
    """The frame's protocol version differs from this package's."""

    def __init__(self, received: int, expected: int) -> None:
        super().__init__(
            f"frame is protocol version {received}, this side speaks {expected}: "
            "update host or firmware so they match"
        )
        self.received = received


class UnknownMessageError(FrameError):
    """A message id this version does not know."""

    def __init__(self, message_id: int, known: int) -> None:
        super().__init__(
            f"unknown message id {message_id} (this version knows 0..{known}): the peer is newer"
        )
        self.message_id = message_id


class OversizedError(FrameError):
    """More bytes without a delimiter than any frame may have."""


class MalformedError(FrameError):
    """The CRC matched but the contents do not decode (a field out of bounds, bytes left over)."""


class NonCanonicalError(FrameError):
    """The contents decode but not in their one canonical encoding (a varint longer than its
    value needs, such as ``80 00`` for 0): the peer's encoder is not postcard's."""


class AuthError(ProtocolError):
    """A control message was refused by the verifier."""


class UnsignedError(AuthError):
    """The message changes robot state but carries no tag: sign it with the robot's key."""


class BadTagError(AuthError):
    """The tag does not match: a wrong key, an altered message, or another session's message."""


class NoSessionError(AuthError):
    """A signed message arrived before any Hello was accepted: send Hello first."""


class SessionExhaustedError(AuthError):
    """The session's counter reached 2⁶⁴−1: send Hello for a new session."""


class ReplayedError(AuthError):
    """The counter is not above the last accepted one of this session."""

    def __init__(self, counter: int, last: int) -> None:
        super().__init__(
            f"control counter {counter} is not above the last accepted {last} of this session: "
            "a replay, or keep counting up"
        )
        self.counter = counter
        self.last = last


class KeyFileError(ProtocolError):
    """The key file cannot be read or is not one line of 64 hex digits."""


class HandshakeError(ProtocolError):
    """The robot refused the Hello (protocol or configuration mismatch)."""


class NackError(ProtocolError):
    """The robot refused a command with a Nack."""

    def __init__(self, command_seq: int, reason: object, detail: object = None) -> None:
        said = f" ({detail})" if detail is not None else ""
        super().__init__(f"robot refused command {command_seq}: {reason}{said}")
        self.command_seq = command_seq
        self.reason = reason
        self.detail = detail  # the Nack's NackDetail (Mode / Argument / Faults), if it had one


class LinkTimeoutError(ProtocolError):
    """No answer from the robot in time: check the link and that the robot is running."""


class BusError(ProtocolError):
    """A CAN frame is not a valid robot-bus frame (critter.dbc)."""
