"""MAVLink FTP (FILE_TRANSFER_PROTOCOL payloads): the opcodes, the header layout and the NAK answer.

The message's 254-byte payload is target_network, target_system, target_component, then a 251-byte FTP
payload: seq (uint16), session, opcode, size, req_opcode, burst_complete, padding (uint8 each), offset
(uint32), data[239] (https://mavlink.io/en/services/ftp.html).
"""

from __future__ import annotations

import struct

HEADER = struct.Struct("<BBB")                 # target_network, target_system, target_component
OPERATION = struct.Struct("<HBBBBBBI")         # seq, session, opcode, size, req_opcode, burst_complete, pad, offset
PAYLOAD_LEN = 251                              # the FTP payload after HEADER

OP_TERMINATE_SESSION = 1
OP_RESET_SESSIONS = 2
OP_LIST_DIRECTORY = 3
OP_OPEN_FILE_RO = 4
OP_READ_FILE = 5
OP_CREATE_FILE = 6
OP_WRITE_FILE = 7
OP_REMOVE_FILE = 8
OP_CREATE_DIRECTORY = 9
OP_REMOVE_DIRECTORY = 10
OP_OPEN_FILE_WO = 11
OP_TRUNCATE_FILE = 12
OP_RENAME = 13
OP_CALC_FILE_CRC32 = 14
OP_BURST_READ_FILE = 15
OP_ACK = 128
OP_NAK = 129

#: Opcodes that only read the vehicle's files (or end a session): everything else may change what it runs.
READ_ONLY_OPS = frozenset({0, OP_TERMINATE_SESSION, OP_RESET_SESSIONS, OP_LIST_DIRECTORY, OP_OPEN_FILE_RO,
                           OP_READ_FILE, OP_CALC_FILE_CRC32, OP_BURST_READ_FILE})

ERR_UNKNOWN_COMMAND = 7
ERR_FILE_PROTECTED = 9


def request(payload: bytes) -> tuple[int, int, int, int, int]:
    """(target_system, target_component, seq, session, opcode) of a zero-extended FTP message payload."""
    _net, tsys, tcomp = HEADER.unpack_from(payload)
    seq, session, opcode = struct.unpack_from("<HBB", payload, HEADER.size)
    return tsys, tcomp, seq, session, opcode


def nak(requester: tuple[int, int], seq: int, session: int, req_opcode: int, error: int) -> bytes:
    """The FILE_TRANSFER_PROTOCOL payload of a NAK (`error`) answering request `seq`/`req_opcode` of
    `requester` (sysid, compid)."""
    op = OPERATION.pack((seq + 1) & 0xFFFF, session, OP_NAK, 1, req_opcode, 0, 0, 0) + bytes([error])
    return HEADER.pack(0, *requester) + op.ljust(PAYLOAD_LEN, b"\0")
