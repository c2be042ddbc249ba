"""The `ftp` guard: MAVLink FTP toward the vehicle may read its files, never change them.

A file written to an autopilot can move it: an ArduPilot Lua script (APM/scripts/) flies the vehicle as it
likes, a PX4 `etc/extras.txt` or `etc/config.txt` runs at boot with parameters of its own, and a parameter
file loaded later undoes every clamp of the `vehicle_param` guard. So only the read-only operations
(list, open read-only, read, burst read, CRC, terminate / reset sessions: `gateway.mavlink.ftp.READ_ONLY_OPS`,
what QGC and MAVProxy use to fetch parameter metadata and logs) pass; every other opcode, known or not,
is denied with an FTP NAK "file protected" in the target's name, so the client gives up at once. Requests
to the gateway's own component never reach this guard (`gateway.own_requests` answers them).
"""

from __future__ import annotations

import math

from gateway.guards.base import Guard, Inbound, Reply, Verdict
from gateway.guards.events import GuardEvent
from gateway.mavlink import ftp, messages


class FtpGuard(Guard):
    """Judges FILE_TRANSFER_PROTOCOL to the vehicle; see the module docstring."""

    name = "ftp"
    msgids = (messages.FILE_TRANSFER_PROTOCOL,)

    def judge(self, frame: Inbound) -> Verdict:
        tsys, tcomp, seq, session, opcode = ftp.request(frame.payload)
        if opcode in ftp.READ_ONLY_OPS:
            return Verdict.pass_()
        if opcode in (ftp.OP_ACK, ftp.OP_NAK):
            reason = "FTP reply from a GCS: the vehicle asked nothing"
            return Verdict.deny(reason, GuardEvent(frame.now, f"FTP op {opcode}", "opcode", "drop", opcode,
                                                   math.nan, reason))
        reason = f"FTP op {opcode} would change the vehicle's files"
        requester = (frame.header.sysid, frame.header.compid)
        reply = Reply(messages.FILE_TRANSFER_PROTOCOL,
                      ftp.nak(requester, seq, session, opcode, ftp.ERR_FILE_PROTECTED), tsys, tcomp)
        return Verdict.deny(reason, GuardEvent(frame.now, f"FTP op {opcode}", "opcode", "deny", opcode, math.nan,
                                               reason, reason), reply=reply)
