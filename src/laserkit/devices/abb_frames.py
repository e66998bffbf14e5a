"""Frames of the laserkit line protocol to an ABB controller (:mod:`laserkit.devices.abb_link`):
one ASCII line ``$<seq>,<VERB>[,<arg>...]*<CRC>\\n`` of at most 80 bytes, its CRC-16, building
and checking single frames, and cutting a byte stream into frames."""

from __future__ import annotations

import binascii
import re
from collections.abc import Sequence
from dataclasses import dataclass

from laserkit.errors import InputError, ProtocolError

__all__ = ["MAX_FRAME_BYTES", "SEQ_MAX", "crc16", "FrameError", "Frame", "encode_frame", "decode_frame", "FrameReader",
           "FIELD_RE", "SEQ_RE", "VERB_RE", "HEX4_RE"]

MAX_FRAME_BYTES = 80
"""Longest frame on the wire, from ``$`` to the line feed inclusive (RAPID strings hold 80 characters)."""
SEQ_MAX = 99999
"""Largest sequence number; the link starts a new session before it would wrap."""
FIELD_RE = re.compile(r"[A-Za-z0-9_.+-]*")
SEQ_RE = re.compile(rb"[0-9]{1,5}")
VERB_RE = re.compile(rb"[A-Z]{2,8}")
HEX4_RE = re.compile(rb"[0-9A-Fa-f]{4}")


def crc16(body: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR) of ``body``.

    Chosen because it detects every error burst up to 16 bits long (so every single corrupted
    byte and every swap of two adjacent bytes), every odd number of flipped bits and all but
    one in 65536 of the other corruptions, unlike an XOR or additive checksum, which cannot see
    two bytes swapped. It needs only byte XOR and shifts, which RAPID has
    (``docs/rapid/LASERKIT.mod``), and Python has it in :func:`binascii.crc_hqx`.
    The check value of ``b"123456789"`` is 0x29B1.
    """
    return binascii.crc_hqx(bytes(body), 0xFFFF)


class FrameError(ProtocolError):
    """A line is not a valid frame.

    Attributes
    ----------
    reason : str
        ``"FORMAT"`` (no ``$``, no ``*CRC`` at the end, bad sequence number or verb),
        ``"CRC"`` (checksum mismatch) or ``"LONG"`` (over :data:`MAX_FRAME_BYTES`).
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Frame:
    """One decoded message.

    Parameters
    ----------
    seq : int
        Sequence number (0 to :data:`SEQ_MAX`); answers carry the number of the command they
        answer, ``NAK`` carries 0 when the sequence number could not be trusted.
    verb : str
        ``HELLO``, ``PING``, ``STATUS``, ``MOVE``, ``GOTO`` (PC to robot) or ``ACK``, ``NAK``,
        ``DONE``, ``ERR`` (robot to PC).
    args : tuple of str
        The remaining comma-separated fields.
    """

    seq: int
    verb: str
    args: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.seq, int) or isinstance(self.seq, bool) or not 0 <= self.seq <= SEQ_MAX:
            raise InputError(f"frame seq: expected an integer in [0, {SEQ_MAX}], got {self.seq!r}")
        if not VERB_RE.fullmatch(self.verb.encode("ascii", "replace")):
            raise InputError(f"frame verb: expected 2-8 upper-case letters, got {self.verb!r}")
        object.__setattr__(self, "args", tuple(self.args))

    @property
    def body(self) -> bytes:
        """The checksummed bytes between ``$`` and ``*``."""
        return ",".join([str(self.seq), self.verb, *self.args]).encode("ascii")

    @property
    def crc(self) -> int:
        """CRC-16 of :attr:`body`."""
        return crc16(self.body)

    def encode(self) -> bytes:
        """The frame on the wire, line feed included (see :func:`encode_frame`)."""
        return encode_frame([str(self.seq), self.verb, *self.args])


def encode_frame(fields: Sequence[str]) -> bytes:
    """Build ``$f0,f1,...*CRC\\n`` from fields.

    Parameters
    ----------
    fields : sequence of str
        Fields, each made of ``A-Z a-z 0-9 _ . + -`` only.

    Returns
    -------
    bytes
        The frame, at most :data:`MAX_FRAME_BYTES` long.

    Raises
    ------
    InputError
        A field holds a forbidden character, or the frame would be too long.
    """
    for f in fields:
        if not isinstance(f, str) or not FIELD_RE.fullmatch(f):
            raise InputError(f"frame field {f!r}: only A-Z a-z 0-9 _ . + - are allowed")
    body = ",".join(fields).encode("ascii")
    frame = b"$" + body + b"*" + f"{crc16(body):04X}".encode("ascii") + b"\n"
    if len(frame) > MAX_FRAME_BYTES:
        raise InputError(f"frame {frame!r} is {len(frame)} bytes, the limit is {MAX_FRAME_BYTES}")
    return frame


def decode_frame(line: bytes) -> Frame:
    """Check and decode one line (without its line feed; a trailing CR is ignored).

    Anything before the last ``$`` is line noise and is skipped.

    Raises
    ------
    FrameError
        The line holds no valid frame; ``reason`` says why.
    """
    line = bytes(line)
    if line.endswith(b"\r"):
        line = line[:-1]
    start = line.rfind(b"$")
    if start < 0:
        raise FrameError("FORMAT", f"no '$' in {line[:40]!r}")
    frame = line[start:]
    if len(frame) + 1 > MAX_FRAME_BYTES:
        raise FrameError("LONG", f"frame of {len(frame) + 1} bytes, the limit is {MAX_FRAME_BYTES}")
    if len(frame) < 6 or frame[-5:-4] != b"*" or not HEX4_RE.fullmatch(frame[-4:]):
        raise FrameError("FORMAT", f"no '*CRC' at the end of {frame!r}")
    body = frame[1:-5]
    if any(b < 0x20 or b > 0x7E for b in body):
        raise FrameError("FORMAT", f"non-printable byte in {frame!r}")
    got, want = int(frame[-4:], 16), crc16(body)
    if got != want:
        raise FrameError("CRC", f"checksum {got:04X} != {want:04X} in {frame!r}")
    parts = body.split(b",")
    if len(parts) < 2 or not SEQ_RE.fullmatch(parts[0]) or not VERB_RE.fullmatch(parts[1]):
        raise FrameError("FORMAT", f"expected '$<seq>,<VERB>,...' in {frame!r}")
    return Frame(int(parts[0]), parts[1].decode("ascii"), tuple(p.decode("ascii") for p in parts[2:]))


class FrameReader:
    """Cut a byte stream into lines (the framing layer, like pyserial's ``LineReader``).

    Bytes arrive in any chunks; a line ends at ``\\n``. A line that grows past ``max_line``
    bytes without a terminator is noise: it is dropped, keeping its tail from the last ``$``
    if that could still be the start of a frame. Lines are returned raw; decode them with
    :func:`decode_frame`.

    Parameters
    ----------
    max_line : int
        Longest line kept, bytes (>= :data:`MAX_FRAME_BYTES`).
    """

    def __init__(self, max_line: int = 4 * MAX_FRAME_BYTES) -> None:
        if max_line < MAX_FRAME_BYTES:
            raise InputError(f"FrameReader max_line must be >= {MAX_FRAME_BYTES}, got {max_line}")
        self._max = int(max_line)
        self._buf = bytearray()
        self.overflows = 0
        """Number of times an over-long line was cut."""

    def feed(self, data: bytes) -> list[bytes]:
        """Add bytes; return the complete lines they finish (without ``\\n``)."""
        self._buf += data
        lines: list[bytes] = []
        while True:
            i = self._buf.find(b"\n")
            if i < 0:
                break
            lines.append(bytes(self._buf[:i]))
            del self._buf[: i + 1]
        if len(self._buf) > self._max:
            self.overflows += 1
            j = self._buf.rfind(b"$")
            keep = self._buf[j:] if j >= 0 and len(self._buf) - j < MAX_FRAME_BYTES else b""
            self._buf = bytearray(keep)
        return lines

    def reset(self) -> None:
        """Forget a partial line (after a reconnect)."""
        self._buf.clear()
