"""Decoder helpers for the link's reader."""
from alfs.protocol import Decoder


def test_wire_bytes_missing_by_hand():
    """The reader's wake-up count: a SAMPLE is 12 body + 2 CRC + COBS byte + delimiter = 16 wire bytes."""
    from alfs.protocol import encode_sample
    from alfs.protocol.encode import encode_reply
    from alfs.protocol.frames import ReplyFrame
    d = Decoder()
    assert d.wire_bytes_missing() == 0                  # boundary
    s = encode_sample(0, 1, 1000, -5)
    assert len(s) == 16
    d.feed(s[:1])
    assert d.wire_bytes_missing() == 11                 # a frame started: at least the shortest device frame
    for k in range(2, 16):
        d.feed(s[k - 1:k])
        assert d.wire_bytes_missing() == 16 - k, k
    assert len(d.feed(s[15:])) == 1 and d.wire_bytes_missing() == 0
    r = encode_reply(ReplyFrame(1, 2, 0, 3))
    assert len(r) == 12
    d.feed(r[:5])
    assert d.wire_bytes_missing() == 7
    d.feed(r[5:])
    d.feed(b"\x05\x13\x99")                              # a header of version 1: length unknown
    assert d.wire_bytes_missing() == 1
