"""MAVLink FTP (FILE_TRANSFER_PROTOCOL payloads): the opcodes, the FTP header layout and the NAK answer.

The message (from the dialect, gateway.mavlink.messages) is target_network, target_system, target_component,
then a 251-byte FTP payload whose own header the dialect does not describe: seq (uint16), session, opcode,
size, req_opcode, burst_complete, padding (uint8 each), offset (uint32), then data
(https://mavlink.io/en/services/ftp.html); that header's layout is `OPERATION`, written here only. Opcodes
and error codes are the dialect's MAV_FTP_OPCODE and MAV_FTP_ERR.
"""

from __future__ import annotations

import struct

from gateway.mavlink import messages

_d = messages.dialect
MSG_FILE_TRANSFER_PROTOCOL = messages.FILE_TRANSFER_PROTOCOL
#: The FTP header inside the message's payload field (the FTP protocol's, not the dialect's).
OPERATION = struct.Struct("<HBBBBBBI")         # seq, session, opcode, size, req_opcode, burst_complete, pad, offset
PAYLOAD_LEN = messages.array_length(MSG_FILE_TRANSFER_PROTOCOL, "payload")      # 251

OP_NONE = _d.MAV_FTP_OPCODE_NONE
OP_TERMINATE_SESSION = _d.MAV_FTP_OPCODE_TERMINATESESSION
OP_RESET_SESSIONS = _d.MAV_FTP_OPCODE_RESETSESSION
OP_LIST_DIRECTORY = _d.MAV_FTP_OPCODE_LISTDIRECTORY
OP_OPEN_FILE_RO = _d.MAV_FTP_OPCODE_OPENFILERO
OP_READ_FILE = _d.MAV_FTP_OPCODE_READFILE
OP_CREATE_FILE = _d.MAV_FTP_OPCODE_CREATEFILE
OP_WRITE_FILE = _d.MAV_FTP_OPCODE_WRITEFILE
OP_REMOVE_FILE = _d.MAV_FTP_OPCODE_REMOVEFILE
OP_CREATE_DIRECTORY = _d.MAV_FTP_OPCODE_CREATEDIRECTORY
OP_REMOVE_DIRECTORY = _d.MAV_FTP_OPCODE_REMOVEDIRECTORY
OP_OPEN_FILE_WO = _d.MAV_FTP_OPCODE_OPENFILEWO
OP_TRUNCATE_FILE = _d.MAV_FTP_OPCODE_TRUNCATEFILE
OP_RENAME = _d.MAV_FTP_OPCODE_RENAME
OP_CALC_FILE_CRC32 = _d.MAV_FTP_OPCODE_CALCFILECRC
OP_BURST_READ_FILE = _d.MAV_FTP_OPCODE_BURSTREADFILE
OP_ACK = _d.MAV_FTP_OPCODE_ACK
OP_NAK = _d.MAV_FTP_OPCODE_NAK

#: Opcodes that only read the vehicle's files (or end a session): everything else may change what it runs.
READ_ONLY_OPS = frozenset({OP_NONE, OP_TERMINATE_SESSION, OP_RESET_SESSIONS, OP_LIST_DIRECTORY, OP_OPEN_FILE_RO,
                           OP_READ_FILE, OP_CALC_FILE_CRC32, OP_BURST_READ_FILE})

ERR_UNKNOWN_COMMAND = _d.MAV_FTP_ERR_UNKNOWNCOMMAND
ERR_FILE_PROTECTED = _d.MAV_FTP_ERR_FILEPROTECTED


def request(payload: bytes) -> tuple[int, int, int, int, int]:
    """(target_system, target_component, seq, session, opcode) of a FILE_TRANSFER_PROTOCOL message payload
    (wire bytes; MAVLink 2 zero truncation undone here)."""
    m = messages.unpack(MSG_FILE_TRANSFER_PROTOCOL, bytes(payload))
    seq, session, opcode = OPERATION.unpack_from(bytes(m["payload"]))[:3]
    return m["target_system"], m["target_component"], seq, session, opcode


def nak(requester: tuple[int, int], seq: int, session: int, req_opcode: int, error: int) -> bytes:
    """The FILE_TRANSFER_PROTOCOL payload of a NAK (`error`) answering request `seq`/`req_opcode` of
    `requester` (sysid, compid)."""
    op = OPERATION.pack((seq + 1) & 0xFFFF, session, OP_NAK, 1, req_opcode, 0, 0, 0) + bytes([error])
    return messages.pack(MSG_FILE_TRANSFER_PROTOCOL, {"target_network": 0, "target_system": requester[0],
                                                      "target_component": requester[1], "payload": op})
