"""Dynamixel Protocol 2.0 framing, written from the protocol's definition (for the simulated bus and tests).

    packet = FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM... | CRC_L CRC_H

LEN counts INST, the parameters and the two CRC bytes. Inside INST..PARAM every FF FF FD is followed by a
stuffed FD (counted in LEN and covered by the CRC). The CRC is CRC-16 with polynomial 0x8005, initial value
0, no reflection, over every byte from the header to the last parameter. A status packet has INST 0x55
followed by an error byte.
"""

from __future__ import annotations

import dataclasses

HEADER = bytes([0xFF, 0xFF, 0xFD, 0x00])
BROADCAST_ID = 0xFE

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REBOOT = 0x08
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93

# Error numbers of the status packet's error byte (bits 0-6); bit 7 is the hardware alert.
ERR_NONE = 0
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7
ERR_ALERT_BIT = 0x80


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_TABLE = _crc_table()


def crc16(data: bytes | bytearray | list[int]) -> int:
    """CRC-16 of Protocol 2.0 (polynomial 0x8005, init 0, MSB first)."""
    crc = 0
    for b in data:
        crc = ((crc << 8) ^ _TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Inserts FD after every FF FF FD of `body` (INST and parameters).

    The bytes before INST (ID and length) never end in FF FF (a length is at most 0x03FF), so the
    lookbehind can start at INST.
    """
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Removes the stuffed FD after every FF FF FD of `body`."""
    out = bytearray()
    i = 0
    while i < len(body):
        b = body[i]
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            if i + 1 < len(body) and body[i + 1] == 0xFD:
                i += 1  # the stuffed byte
        i += 1
    return bytes(out)


def build_packet(dxl_id: int, instruction: int, params: bytes | list[int] = b"") -> bytes:
    """A complete, stuffed, CRC-terminated Protocol 2.0 packet."""
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    packet = HEADER + bytes([dxl_id, length & 0xFF, (length >> 8) & 0xFF]) + body
    crc = crc16(packet)
    return packet + bytes([crc & 0xFF, crc >> 8])


def build_status(dxl_id: int, error: int = 0, params: bytes | list[int] = b"") -> bytes:
    """A status (reply) packet: instruction 0x55, the error byte, then the parameters."""
    return build_packet(dxl_id, INST_STATUS, bytes([error & 0xFF]) + bytes(params))


@dataclasses.dataclass(frozen=True)
class Packet:
    dxl_id: int
    instruction: int
    params: bytes  # unstuffed; for a status packet params[0] is the error byte
    crc_ok: bool


def parse_packets(buffer: bytearray) -> list[Packet]:
    """Takes every complete packet off the front of `buffer` (in place); junk before a header is dropped."""
    out = []
    while True:
        start = buffer.find(HEADER)
        if start < 0:
            # keep a possible partial header at the end
            keep = 0
            for k in (3, 2, 1):
                if len(buffer) >= k and bytes(buffer[-k:]) == HEADER[:k]:
                    keep = k
                    break
            del buffer[: len(buffer) - keep]
            return out
        del buffer[:start]
        if len(buffer) < 7:
            return out
        length = buffer[5] | (buffer[6] << 8)
        total = 7 + length
        if length < 3:
            del buffer[:4]  # not a packet: resynchronise after this header
            continue
        if len(buffer) < total:
            return out
        raw = bytes(buffer[:total])
        del buffer[:total]
        crc_ok = crc16(raw[:-2]) == (raw[-2] | (raw[-1] << 8))
        body = unstuff(raw[7:-2])
        out.append(Packet(raw[4], body[0], body[1:], crc_ok))
