import pytest

from hil.codec.crc import crc8_sae_j1850, frame_crc

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


def bitwise_crc8(data: bytes) -> int:
    # Reference written from the definition (shift register, one bit at a time), independent of the table.
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_check_value() -> None:
    assert crc8_sae_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        # AUTOSAR CRC library specification, SAE J1850 examples.
        (bytes([0x00, 0x00, 0x00, 0x00]), 0x59),
        (bytes([0xF2, 0x01, 0x83]), 0x37),
        (bytes([0x0F, 0xAA, 0x00, 0x55]), 0x79),
        (bytes([0x00, 0xFF, 0x55, 0x11]), 0xB8),
        (bytes([0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF]), 0xCB),
        (bytes([0x92, 0x6B, 0x55]), 0x8C),
        (bytes([0xFF, 0xFF, 0xFF, 0xFF]), 0x74),
    ],
)
def test_autosar_examples(data: bytes, expected: int) -> None:
    assert crc8_sae_j1850(data) == expected


def test_table_matches_bitwise_definition() -> None:
    for n in range(300):
        data = bytes((n * 37 + k * 11) & 0xFF for k in range(n % 12))
        assert crc8_sae_j1850(data) == bitwise_crc8(data)


def test_frame_crc_covers_id_and_skips_crc_byte() -> None:
    data = bytes([0xAB, 1, 2, 3, 4, 5, 6, 7])
    expected = crc8_sae_j1850(bytes([0x11, 0x01, 1, 2, 3, 4, 5, 6, 7]))
    assert frame_crc(0x111, data) == expected
    assert frame_crc(0x111, bytes([0x00]) + data[1:]) == expected
    assert frame_crc(0x112, data) != expected


def test_frame_crc_of_an_eight_byte_frame_is_the_table_walk() -> None:
    # the unrolled path for 8-byte frames against the generic walk over the id's two bytes and data[1:]
    for n in range(500):
        can_id = (n * 97) & 0x7FF
        data = bytes((n * 31 + k * 53 + k * k) & 0xFF for k in range(8))
        assert frame_crc(can_id, data) == crc8_sae_j1850(bytes([can_id & 0xFF, can_id >> 8]) + data[1:])
        assert frame_crc(can_id, data[:7]) == crc8_sae_j1850(bytes([can_id & 0xFF, can_id >> 8]) + data[1:7])
