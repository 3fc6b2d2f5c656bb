"""MAVLink 2 message signing (the MAVLink guide's "Message Signing"), checked and applied per frame.

A signed MAVLink 2 frame has incompat flag 0x01 set and 13 bytes after its CRC: link id (1 byte),
timestamp (6 bytes, little-endian, in 10 us units since 2015-01-01 00:00 GMT) and signature, the
first 6 bytes of SHA-256(secret_key + header + payload + CRC + link id + timestamp).

The 32-byte key is the SHA-256 of a passphrase, as MAVProxy's `signing setup` and QGroundControl
derive it. A frame is accepted when its signature matches, and its timestamp is newer than the last
one accepted from the same stream (the link it came in on, its link id, system and component) or, for
a stream not heard yet, not more than one minute behind our own timestamp. Unlike pymavlink's check,
the stream's timestamp is recorded only after the signature has matched: a forged frame with a high
timestamp changes no state. Our own timestamp follows newer ones we accept, but never further than
MAX_LEAD_TICKS past the wall clock, and never past the 48 bits the field has (a key holder's wild
clock must not make our next signature unpackable).

Pure: no sockets; the wall clock is a constructor argument (time.time unless given).
"""

from __future__ import annotations

import hashlib
import hmac
import time
from pathlib import Path
from typing import Callable

from quadsitl.common.mav import mavlink

STX_V2 = 0xFD
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13  # link id + timestamp + signature
EPOCH_OFFSET_S = 1420070400  # 2015-01-01 00:00:00 GMT in Unix seconds
TICKS_PER_S = 100_000  # timestamps count 10 us
NEW_STREAM_WINDOW = 60 * TICKS_PER_S  # a new stream may start at most one minute behind us
MAX_LEAD_TICKS = 86_400 * TICKS_PER_S  # our timestamp runs at most a day ahead of the wall clock
MAX_TIMESTAMP = (1 << 48) - 1
ALLOWED_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})  # radios cannot sign

# what check() says of a frame
OK = "ok"
UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad_signature"
REPLAYED = "replayed"


class SigningError(ValueError):
    """A key file that cannot be used."""


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte secret key of a passphrase: its SHA-256 (MAVProxy, QGroundControl)."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def read_key_file(path: str | Path) -> bytes:
    """The key of the passphrase a file holds (surrounding whitespace and the newline ignored)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningError(f"signing key file {str(path)!r}: {getattr(exc, 'strerror', None) or exc}") from None
    passphrase = text.strip()
    if not passphrase:
        raise SigningError(f"signing key file {str(path)!r}: empty (it must hold a passphrase)")
    return key_from_passphrase(passphrase)


def unix_to_timestamp(unix_s: float) -> int:
    """A signing timestamp (10 us units since 2015) from Unix seconds."""
    return max(0, int((unix_s - EPOCH_OFFSET_S) * TICKS_PER_S))


def is_signed(frame: bytes) -> bool:
    """A MAVLink 2 frame with the signed flag and room for its 13 signature bytes."""
    return (len(frame) >= 12 + SIGNATURE_LEN and frame[0] == STX_V2 and bool(frame[2] & IFLAG_SIGNED)
            and len(frame) == 12 + frame[1] + SIGNATURE_LEN)


def frame_timestamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


class Signing:
    """One secret key, our own timestamp, and the last timestamp accepted from each stream."""

    def __init__(self, key: bytes, clock: Callable[[], float] = time.time) -> None:
        self._key = b""
        self.streams: dict[tuple, int] = {}  # (link, link id, system, component) -> last timestamp
        self._clock = clock
        self.timestamp = unix_to_timestamp(clock())
        self.set_key(key)

    @property
    def key(self) -> bytes:
        return self._key

    def set_key(self, key: bytes, initial_timestamp: int = 0) -> None:
        """Use a new key (a SETUP_SIGNING rotation); our timestamp never goes back."""
        if len(key) != 32:
            raise SigningError(f"a signing key has 32 bytes, not {len(key)}")
        self._key = bytes(key)
        self._follow(initial_timestamp)

    def _follow(self, stamp: int) -> None:
        """Move our timestamp up to a newer one, within MAX_LEAD_TICKS of the wall clock."""
        bound = min(MAX_TIMESTAMP - 1, unix_to_timestamp(self._clock()) + MAX_LEAD_TICKS)
        if self.timestamp < stamp:
            self.timestamp = max(self.timestamp, min(stamp, bound))

    def now(self) -> int:
        """Our timestamp: the wall clock's, or the newest we have sent or accepted if that is later."""
        return max(self.timestamp, unix_to_timestamp(self._clock()))

    def _signature(self, signed_part: bytes) -> bytes:
        return hashlib.sha256(self._key + signed_part).digest()[:6]

    def verify(self, frame: bytes) -> bool:
        """The signature matches our key (timestamps not looked at, no state changed)."""
        return is_signed(frame) and hmac.compare_digest(self._signature(frame[:-6]), frame[-6:])

    def check(self, frame: bytes, link: str = "") -> str:
        """OK, UNSIGNED, BAD_SIGNATURE or REPLAYED; an OK frame's timestamp is recorded for its stream.

        `link` names the link the frame came in on: two ground stations that both sign as 255/190 on
        link id 0 are two streams, not each other's replays."""
        if not (len(frame) > 2 and frame[0] == STX_V2 and frame[2] & IFLAG_SIGNED):
            return UNSIGNED
        if not self.verify(frame):
            return BAD_SIGNATURE
        stamp = frame_timestamp(frame)
        stream = (link, frame[-SIGNATURE_LEN], frame[5], frame[6])  # link, link id, system, component
        last = self.streams.get(stream)
        if last is None:
            if stamp + NEW_STREAM_WINDOW < self.now():
                return REPLAYED
        elif stamp <= last:
            return REPLAYED
        self.streams[stream] = stamp
        self._follow(stamp)
        return OK

    def sign(self, frame: bytes, link_id: int) -> bytes:
        """A MAVLink 2 frame signed for `link_id` (flag set, CRC redone, 13 bytes appended).

        Frames already signed (by a ground station) and MAVLink 1 frames are returned as they are.
        """
        if len(frame) < 12 or frame[0] != STX_V2 or frame[2] & IFLAG_SIGNED:
            return frame
        end = 10 + frame[1]
        msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
        cls = mavlink.mavlink_map.get(msgid)
        if cls is None or len(frame) != end + 2:
            return frame  # not a frame we can re-check: pass it on untouched
        body = bytearray(frame[:end])
        body[2] |= IFLAG_SIGNED  # the flags are inside the CRC: recompute it with the CRC extra
        crc = mavlink.x25crc(body[1:])
        crc.accumulate(bytes((cls.crc_extra,)))
        body += crc.crc.to_bytes(2, "little")
        self.timestamp = stamp = min(MAX_TIMESTAMP, max(self.timestamp + 1, unix_to_timestamp(self._clock())))
        body.append(link_id & 0xFF)
        body += stamp.to_bytes(6, "little")
        body += self._signature(bytes(body))
        return bytes(body)
