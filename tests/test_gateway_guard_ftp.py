"""gateway.guards.ftp: MAVLink FTP toward the vehicle may read its files, never write them (a Lua script or a
boot file flies the vehicle as it likes). Frames run through the real runner (tests/gateway_guards_support.py)."""

from __future__ import annotations

import pytest

from gateway_guards_support import GCS, gcs_frame, make_guards, make_state
from gateway.mavlink import ftp


def request(opcode: int, seq: int = 7, session: int = 2, target: tuple[int, int] = (1, 1)):
    payload = ftp.OPERATION.pack(seq, session, opcode, 0, 0, 0, 0, 0).ljust(ftp.PAYLOAD_LEN, b"\0")
    return gcs_frame(GCS.file_transfer_protocol_encode(0, *target, list(payload)))


@pytest.fixture
def g():
    return make_guards(make_state())


@pytest.mark.parametrize("opcode", sorted(ftp.READ_ONLY_OPS))
def test_reading_the_vehicles_files_passes_unchanged(g, opcode: int) -> None:
    header, frame = request(opcode)
    assert g.play(header, frame) == frame
    assert g.rec.to_gcs == []


@pytest.mark.parametrize("opcode", [ftp.OP_CREATE_FILE, ftp.OP_WRITE_FILE, ftp.OP_REMOVE_FILE, ftp.OP_CREATE_DIRECTORY,
                                    ftp.OP_REMOVE_DIRECTORY, ftp.OP_OPEN_FILE_WO, ftp.OP_TRUNCATE_FILE, ftp.OP_RENAME,
                                    16, 200])
def test_writing_or_an_unknown_opcode_is_denied_with_a_nak_in_the_targets_name(g, opcode: int) -> None:
    header, frame = request(opcode, target=(1, 0))                    # broadcast component: judged as well
    assert g.play(header, frame) is None
    nak, = g.rec.gcs_messages()
    op = ftp.OPERATION.unpack_from(bytes(nak.payload))
    assert (nak.get_type(), nak.get_srcSystem(), nak.target_system, nak.target_component) == (
        "FILE_TRANSFER_PROTOCOL", 1, 245, 190)
    assert (op[0], op[1], op[2], op[4], nak.payload[ftp.OPERATION.size]) == (8, 2, ftp.OP_NAK, opcode,
                                                                           ftp.ERR_FILE_PROTECTED)
    assert any(f"FTP op {opcode}" in text for text, _sev in g.rec.texts)


def test_an_ftp_reply_from_a_gcs_is_dropped_without_an_answer(g) -> None:
    header, frame = request(ftp.OP_ACK)
    assert g.play(header, frame) is None and g.rec.to_gcs == []
