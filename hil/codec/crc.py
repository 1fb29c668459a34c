"""CRC-8 SAE J1850, the checksum of every frame (AUTOSAR E2E profiles 1 and 2 use the same CRC).

Polynomial 0x1D, initial value 0xFF, final XOR 0xFF, no reflection. Check value: crc8_sae_j1850(b"123456789") == 0x4B.
"""

from collections.abc import Iterable

POLYNOMIAL = 0x1D
INITIAL = 0xFF
XOR_OUT = 0xFF


def _table(polynomial: int) -> tuple[int, ...]:
    # One entry per possible byte value: the remainder of that byte shifted through the MSB-first division.
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ polynomial) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


TABLE = _table(POLYNOMIAL)


def crc8_sae_j1850(data: Iterable[int], crc: int = INITIAL) -> int:
    """CRC-8 SAE J1850 of `data` (bytes or any iterable of 0..255)."""
    table = TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ XOR_OUT


def frame_crc(arbitration_id: int, data: bytes, crc_byte: int = 0) -> int:
    """Checksum of one frame: the 11-bit id as two bytes (low, high), then every data byte except the CRC byte.

    Folding the id in makes a payload that arrives under another id (frames with the same layout, such as the cap
    and rod pressure frames) fail the check.
    """
    crc = crc_seed(arbitration_id)
    if crc_byte == 0:
        if len(data) == 8:  # every frame of the DBC: the table walk unrolled (no slice, no loop; 3x faster)
            t = TABLE
            crc = t[t[t[t[crc ^ data[1]] ^ data[2]] ^ data[3]] ^ data[4]]
            return t[t[t[crc ^ data[5]] ^ data[6]] ^ data[7]] ^ XOR_OUT
        return crc8_sae_j1850(data[1:], crc)
    return crc8_sae_j1850(data[:crc_byte] + data[crc_byte + 1 :], crc)


def crc_seed(arbitration_id: int) -> int:
    """The CRC register after the id's two bytes (low, high); cached because a bus has only a handful of ids."""
    seed = _SEEDS.get(arbitration_id)
    if seed is None:
        seed = TABLE[TABLE[INITIAL ^ (arbitration_id & 0xFF)] ^ ((arbitration_id >> 8) & 0xFF)]
        _SEEDS[arbitration_id] = seed
    return seed


_SEEDS: dict[int, int] = {}
