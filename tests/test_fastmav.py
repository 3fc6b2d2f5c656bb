"""The lean MAVLink framer against pymavlink's own packing, and against junk."""

import gc

import numpy as np
import pytest

from quadsitl.common.fastmav import BadData, FastPacker, FastParser, Unknown
from quadsitl.common.mav import codec, mavlink


@pytest.fixture
def frames():
    m = codec(1, 51)
    return {
        "sensor": m.hil_sensor_encode(7, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0, 0.0, 10.0, 20.0, 0x1FFF, 0).pack(m),
        "controls": m.hil_actuator_controls_encode(5, [0.5] * 4 + [0.0] * 12, 129, 1).pack(m),
        "heartbeat": m.heartbeat_encode(2, 12, 0, 0, 0).pack(m),
        "debug": m.debug_vect_encode(b"gamma", 9, 1.0, 2.0, 3.0).pack(m),
    }


def types(msgs):
    return [m.get_type() for m in msgs]


def test_packs_exactly_as_pymavlink(frames):
    p = FastPacker(1, 51)
    assert p.pack("HIL_SENSOR", 7, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0, 0.0, 10.0, 20.0, 0x1FFF, 0) == frames["sensor"]
    p.seq = 0
    assert p.pack("HIL_ACTUATOR_CONTROLS", 5, [0.5] * 4 + [0.0] * 12, 129, 1) == frames["controls"]
    p.seq = 0
    assert p.pack("DEBUG_VECT", b"gamma", 9, 1.0, 2.0, 3.0) == frames["debug"]
    assert p.seq == 1  # sequence numbers advance per packet


def test_fast_and_slow_decoding_agree(frames):
    fast = FastParser(["HIL_SENSOR", "HIL_ACTUATOR_CONTROLS", "DEBUG_VECT"])
    out = fast.parse(frames["sensor"] + frames["controls"] + frames["debug"] + frames["heartbeat"])
    assert types(out) == ["HIL_SENSOR", "HIL_ACTUATOR_CONTROLS", "DEBUG_VECT", "HEARTBEAT"]
    assert out[0].zacc == pytest.approx(-9.8) and out[0].fields_updated == 0x1FFF
    assert out[1].controls[:4] == (0.5,) * 4 and out[1].mode == 129
    assert out[2].name == "gamma"
    assert out[3].autopilot == 12


def test_junk_is_dropped_and_counted_and_nothing_valid_is_lost(frames):
    p = FastParser(["HIL_SENSOR"])
    good = frames["sensor"]
    cases = [
        b"junk" + good,
        b"\xfd\x05\x00" + good,  # a start byte and a short header in junk
        b"\xfd\x20\x00\x00\x00\x01\x01\xff\xff\xff" + b"x" * 10 + good,  # looks like a frame of an unknown id
        b"\xfe\x03\x00\x01\x01" + good,  # a MAVLink 1 start byte in junk
        good[:-1] + bytes([good[-1] ^ 0xFF]) + good,  # a bit-flipped CRC
    ]
    for data in cases:
        out = p.parse(data)
        assert types(out)[-1] == "HIL_SENSOR", data[:12]
        assert isinstance(out[0], BadData)
    rng = np.random.default_rng(3)
    for _ in range(300):
        junk = rng.integers(0, 256, size=int(rng.integers(1, 80)), dtype=np.uint8).tobytes()
        assert types(p.parse(junk + good))[-1] == "HIL_SENSOR"


def test_unknown_message_ids_are_reported_as_unknown():
    payload = b"\x01\x02"
    head = bytes([0xFD, len(payload), 0, 0, 0, 1, 1]) + (40000).to_bytes(3, "little")
    frame = head + payload + b"\x00\x00"
    out = FastParser().parse(frame)
    assert len(out) == 1 and isinstance(out[0], Unknown) and out[0].msgid == 40000


def test_stream_keeps_a_split_frame_even_after_junk(frames):
    p = FastParser(["HIL_SENSOR"], stream=True)
    data = b"junk" + frames["sensor"]
    assert types(p.parse(data[:20])) == ["BAD_DATA"]
    assert types(p.parse(data[20:])) == ["HIL_SENSOR"]


def test_mavlink1_frames_are_understood():
    m1 = mavlink.MAVLink(None, srcSystem=255, srcComponent=0)
    m1.WIRE_PROTOCOL_VERSION = "1.0"
    hb = m1.heartbeat_encode(6, 8, 0, 0, 4).pack(m1, force_mavlink1=True)
    assert hb[0] == 0xFE
    assert types(FastParser().parse(b"zz" + hb)) == ["BAD_DATA", "HEARTBEAT"]


def test_a_stream_stalled_on_a_stray_start_byte_resynchronises(frames):
    p = FastParser(["HIL_SENSOR"], stream=True)
    assert types(p.parse(b"\xfd\xff" + frames["sensor"])) == []  # looks like the start of a 267-byte frame
    assert p.pending
    out = p.resync()  # what the loops do when no more bytes come
    assert types(out)[0] == "BAD_DATA" and types(out)[-1] == "HIL_SENSOR" and not p.pending


def described(msgs):
    """A parse result as plain values: every message's type and fields, junk with its bytes and reason."""
    out = []
    for m in msgs:
        if isinstance(m, BadData):
            out.append(("BAD", m.data, m.reason))
        elif isinstance(m, Unknown):
            out.append(("UNKNOWN", m.msgid))
        elif hasattr(m, "_asdict"):
            # as tuple.__new__ makes one (C or Python); the hash check can fail only where tuples cache their hash (3.14 on)
            assert hash(m) == hash(tuple(m)) and gc.is_tracked(m)
            out.append((type(m), m.get_type(), tuple(m), [tuple(map(type, v)) if type(v) is tuple else type(v) for v in m]))
        elif hasattr(m, "decode"):  # Lazy
            out.append((type(m), m.get_type(), m.spec, m.payload, m.time_usec, tuple(m.decode())))
        elif hasattr(m, "get_msgbuf"):
            out.append((m.get_type(), bytes(m.get_msgbuf())))
        else:
            out.append((m.get_type(),))
    return out


def _v2_frame(name: str, payload: bytes, signed: bool = False) -> bytes:
    """A MAVLink 2 frame of `name` carrying `payload` as it is (not trimmed), its CRC right; `signed`: flagged
    as signed and followed by a 13-byte signature (link id, stamp, signature: not checked by the framer)."""
    from quadsitl.common.fastmav import _crc, msg_id

    mid = msg_id(name)
    body = bytes([0xFD, len(payload), 1 if signed else 0, 0, 0, 1, 1, mid & 0xFF, (mid >> 8) & 0xFF, mid >> 16]) + payload
    crc = _crc(bytes([mavlink.mavlink_map[mid].crc_extra]), _crc(body[1:], 0xFFFF))
    return body + crc.to_bytes(2, "little") + (bytes(range(1, 14)) if signed else b"")


def _messy_datagram(rng, parts: list[bytes], good: int) -> bytes:
    """1..6 pieces: whole frames of `parts`, random junk, or one of the first `good` frames with a bit
    flipped or cut short."""
    pieces = []
    for _ in range(int(rng.integers(1, 7))):
        r = rng.random()
        if r < 0.5:
            pieces.append(parts[int(rng.integers(len(parts)))])
        elif r < 0.8:
            pieces.append(rng.integers(0, 256, size=int(rng.integers(1, 40)), dtype=np.uint8).tobytes())
        else:  # a real frame with one byte flipped or cut short
            f = bytearray(parts[int(rng.integers(good))])
            if rng.random() < 0.5:
                f[int(rng.integers(len(f)))] ^= 1 << int(rng.integers(8))
            else:
                f = f[: int(rng.integers(1, len(f)))]
            pieces.append(bytes(f))
    return b"".join(pieces)


@pytest.mark.parametrize("use_c", [True, False])
def test_the_frame_splitter_keeps_the_very_frames_that_decoding_keeps(frames, use_c):
    """FrameSplitter (a .tlog's frames, nothing decoded) against pymavlink decoding each frame and taking its
    bytes back: the same frames, byte for byte, among junk, bad CRCs, cut frames, unknown ids, MAVLink 1 and
    signed frames."""
    from quadsitl.common import fastmav
    from quadsitl.common.fastmav import FrameSplitter, is_bad, is_unknown

    if use_c and fastmav._framing is None:
        pytest.skip("the optional C framing is not built here")
    m1 = mavlink.MAVLink(None, srcSystem=255, srcComponent=0)
    m1.WIRE_PROTOCOL_VERSION = "1.0"
    parts = [*frames.values(), _v2_frame("HEARTBEAT", bytes(9), signed=True),
             m1.heartbeat_encode(6, 8, 0, 0, 4).pack(m1, force_mavlink1=True),
             bytes([0xFD, 2, 0, 0, 0, 1, 1]) + (40000).to_bytes(3, "little") + b"\x01\x02\x00\x00", b"\xfd", b"\xfe\x09"]
    splitter, reference = FrameSplitter(use_c=use_c), FastParser(use_c=use_c)
    rng = np.random.default_rng(5)
    kept = 0
    for _ in range(2000):
        data = _messy_datagram(rng, parts, good=5)
        want = [bytes(m.get_msgbuf()) for m in reference.parse(data) if not (is_bad(m) or is_unknown(m))]
        assert splitter.frames(data) == want, data
        kept += len(want)
    assert kept > 2000  # the datagrams held frames to keep, not only junk


def test_c_framing_scans_and_packs_byte_for_byte_as_the_python(frames):
    """common/_framing.c against the Python scan: fuzzed datagrams and streams, cut anywhere, give the same
    messages, junk (bytes and reason), tails and pending state; packed frames are the same bytes."""
    from quadsitl.common import fastmav

    if fastmav._framing is None:
        pytest.skip("the optional C framing is not built here")
    rng = np.random.default_rng(11)
    m1 = mavlink.MAVLink(None, srcSystem=255, srcComponent=0)
    m1.WIRE_PROTOCOL_VERSION = "1.0"
    parts = list(frames.values()) + [m1.heartbeat_encode(6, 8, 0, 0, 4).pack(m1, force_mavlink1=True),
                                     bytes([0xFD, 2, 0, 0, 0, 1, 1]) + (40000).to_bytes(3, "little") + b"\x01\x02\x00\x00",
                                     b"\xfd", b"\xfe", b"\xfd\xff", b"\xfd\x05\x00\x00\x00\x01",
                                     FastPacker(1, 1).pack("HIL_STATE_QUATERNION", 5, [0.0] * 4, *[0.0] * 3, *[0] * 11),  # time from 1 byte
                                     codec(1, 51).hil_state_quaternion_encode(2**63 + 2**56 + 3, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3,
                                                                             1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9).pack(codec(1, 51)),
                                     FastPacker(1, 1).pack("HIL_SENSOR", 3, *[0.0] * 13, 0, 0),  # trimmed to one byte
                                     # MAVLink 1 frames of a fast and a lazy type (never trimmed)
                                     m1.hil_sensor_encode(9, *[0.5] * 13, 7, 0).pack(m1, force_mavlink1=True),
                                     m1.hil_state_quaternion_encode(2**40 + 1, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3,
                                                                    1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9).pack(m1, force_mavlink1=True),
                                     # payloads past the struct's size (a newer dialect's extensions) and of no bytes
                                     _v2_frame("HIL_SENSOR", bytes(range(1, 68)) + b"\x07\x08"),
                                     _v2_frame("HIL_ACTUATOR_CONTROLS", bytes(range(81)) + bytes(10)),
                                     _v2_frame("HIL_STATE_QUATERNION", b""), _v2_frame("HIL_SENSOR", b"")]
    # the C decodes fast types (HIL_ACTUATOR_CONTROLS with its array), lazy and skipped ones itself; a fast type with
    # a char field (DEBUG_VECT's name) and every other one it hands back to the Python's _decode
    configs = [dict(fast=["HIL_SENSOR"], lazy=["HIL_ACTUATOR_CONTROLS"], skip=["DEBUG_VECT"]),
               dict(fast=["HIL_ACTUATOR_CONTROLS", "DEBUG_VECT", "HIL_SENSOR"], lazy=["HIL_STATE_QUATERNION", "HIL_SENSOR"],
                    skip=["HEARTBEAT", "HIL_ACTUATOR_CONTROLS", "DEBUG_VECT"])]  # (fast wins over lazy and skipped)
    scanned = 0
    for stream, kinds in ((False, configs[0]), (True, configs[0]), (False, configs[1]), (True, configs[1])):
        c, py = FastParser(stream=stream, use_c=True, **kinds), FastParser(stream=stream, use_c=False, **kinds)
        assert c.use_c and not py.use_c
        for _ in range(1500):
            data = _messy_datagram(rng, parts, good=4)
            cuts = sorted(rng.integers(0, len(data) + 1, size=int(rng.integers(0, 3))).tolist()) if stream else []
            for a, b in zip([0, *cuts], [*cuts, len(data)]):
                assert described(c.parse(data[a:b])) == described(py.parse(data[a:b])), data
                assert c.pending == py.pending and c._tail == py._tail
                scanned += 1
            if stream and rng.random() < 0.3:
                assert described(c.resync()) == described(py.resync())
        data = bytearray(frames["sensor"] + b"junk")  # a bytearray keeps its type, as in the Python
        got, want = c.parse(data), py.parse(data)
        assert described(got) == described(want)
        assert [type(getattr(m, "data", None)) for m in got] == [type(getattr(m, "data", None)) for m in want]
    assert scanned > 6000
    pc, pp = FastPacker(1, 51, use_c=True), FastPacker(1, 51, use_c=False)
    for i in range(600):  # every sequence number wraps; zero payloads keep one byte
        values = rng.normal(0, 10, 13).tolist() if i % 3 else [0.0] * 13
        args = (int(rng.integers(0, 2**40)), *values, int(rng.integers(0, 2**31)), int(rng.integers(0, 255)))
        assert pc.pack("HIL_SENSOR", *args) == pp.pack("HIL_SENSOR", *args)
        assert pc.pack("HEARTBEAT", 2, 12, 0, 0, 0) == pp.pack("HEARTBEAT", 2, 12, 0, 0, 0)
    assert pc.seq == pp.seq
    zero = (0, *[0.0] * 13, 0, 0)  # an all-zero payload: trimmed to one byte, both ways
    packed = pc.pack("HIL_SENSOR", *zero)
    assert packed == pp.pack("HIL_SENSOR", *zero) and packed[1] == 1
    payload = bytes(range(1, 65))
    for data in (payload, bytearray(payload), memoryview(payload)):  # a packed payload framed as it is, any buffer
        assert pc.frame("HIL_STATE_QUATERNION", data) == pp.frame("HIL_STATE_QUATERNION", data)
    framed = []
    real = fastmav._framing.frame_v2
    fastmav._framing.frame_v2 = lambda *a: framed.append(a[0]) or real(*a)  # the C framed what it was given
    try:
        pc.pack("HEARTBEAT", 2, 12, 0, 0, 0)
    finally:
        fastmav._framing.frame_v2 = real
    assert len(framed) == 1
    for packer in (pc, pp):  # a header field out of range is struct's error either way
        packer.system = 300
        with pytest.raises(Exception) as err:
            packer.pack("HEARTBEAT", 2, 12, 0, 0, 0)
        assert type(err.value).__name__ == "error"


def test_a_wire_struct_is_pymavlinks_once_its_order_is_the_one_expected():
    """fastmav.wire_struct: pymavlink's payload struct for a hot path that packs in wire order itself; a
    message whose wire order is not the one given is refused (at import, where the hot paths ask for it)."""
    from quadsitl.common.fastmav import wire_struct
    from quadsitl.common.mav import mavlink

    s = wire_struct("HIL_ACTUATOR_CONTROLS", ("time_usec", "flags", "controls", "mode"))
    assert s is mavlink.MAVLink_hil_actuator_controls_message.unpacker
    with pytest.raises(ValueError, match="HIL_ACTUATOR_CONTROLS: the wire order is"):
        wire_struct("HIL_ACTUATOR_CONTROLS", ("time_usec", "controls", "mode", "flags"))  # declaration order


def test_the_c_scan_refuses_a_decoder_it_cannot_follow():
    """split's decoders come from FastParser; one of another shape (a plain tuple type, which would read as a
    raw item, a class other than Lazy's three slots, an unknown kind) is a TypeError, never a wrong object."""
    from quadsitl.common import fastmav
    from quadsitl.common.fastmav import _CRC_EXTRAS, msg_id

    if fastmav._framing is None:
        pytest.skip("the optional C framing is not built here")
    data = FastPacker(1, 1).pack("HIL_SENSOR", 3, *[1.0] * 13, 0, 0)
    mid = msg_id("HIL_SENSOR")
    unpacker = fastmav._spec(mid).unpacker
    for how in [(0, tuple, unpacker, 64, None), (0, int, unpacker, 64, None), (1, int, None), (1, dict, None), (5,),
                (7, None), (0, fastmav.fast_type("HIL_SENSOR"), unpacker, 64, [(0, 1)]), [0]]:
        with pytest.raises(TypeError):
            fastmav._framing.split(data, False, _CRC_EXTRAS, {mid: how})
    good = FastParser(["HIL_SENSOR"])._decoders[mid]
    assert fastmav._framing.split(data, False, _CRC_EXTRAS, {mid: good})[1:] == (len(data), 0)
