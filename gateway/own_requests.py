"""GCS requests to the gateway's own component (the vehicle's sysid, component 191): answered, not forwarded.

Router guards that run before the guard runner's:

* PARAM_REQUEST_LIST/READ and PARAM_SET (`gateway.params`): answered; addressed to (sysid, 191) they are
  NOT forwarded; with target component 0 (broadcast) they are answered AND forwarded (then judged like any
  other frame by the runner). An accepted set is applied live and persisted by the `ParamServer`; whether
  the frame was signed (`signing.authenticated`) decides whether it may relax a limit (`params.relax`).
* MAVLink-FTP addressed to 191: NAKed (the gateway has no file system to offer), not forwarded.
* COMMAND_LONG / COMMAND_INT addressed to (sysid, 191): answered with a COMMAND_ACK in the component's
  name and not forwarded (the vehicle would drop them unanswered, and no guard judges or announces them:
  they do not reach the vehicle). Implemented: MAV_CMD_REQUEST_MESSAGE for the messages the component
  sends on request (`OwnRequests.requestable`: HEARTBEAT), ACCEPTED and sent; for any other message
  DENIED. Every other command: MAV_RESULT_UNSUPPORTED (MAVProxy's `arm throttle` on `vehicle 1:191`).
  Broadcast commands (target component 0) go on to the guards and the vehicle as before.

Every frame kept from the vehicle still goes to `record_consumed` (the tlog).
"""

from __future__ import annotations

import math
from typing import Callable

from gateway.component import (MAV_COMP_ID_ONBOARD_COMPUTER, MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED,
                               MAV_RESULT_UNSUPPORTED, Component)
from gateway.guards.commands import CMD, decode_command
from gateway.mavlink import frames, messages, signing
from gateway.mavlink.links import Link
from gateway.mavlink.router import Router
from gateway.params import HANDLED_MSGIDS as PARAM_MSGIDS, ParamServer, request_target
from gateway.vehicle.state import VehicleState

REQUEST_MESSAGE = CMD["REQUEST_MESSAGE"]


class OwnRequests:
    """Installs the own component's router guards; see the module docstring."""

    def __init__(self, router: Router, component: Component, params: ParamServer, state: VehicleState,
                 record_consumed: Callable[[bytes], None]) -> None:
        self.component = component
        self.params = params
        self.state = state
        self.record_consumed = record_consumed
        for msgid in PARAM_MSGIDS:
            router.add_guard(msgid, self._param_request)
        router.add_guard(messages.FILE_TRANSFER_PROTOCOL, self._ftp)
        for msgid in (messages.COMMAND_LONG, messages.COMMAND_INT):
            router.add_guard(msgid, self._command)
        #: MAV_CMD_REQUEST_MESSAGE param1 (msgid) -> what sends that message of the component now.
        self.requestable: dict[int, Callable[[], None]] = {messages.HEARTBEAT: component.heartbeat}

    def _addressed_to_me(self, tsys: int, tcomp: int) -> bool:
        return tcomp == MAV_COMP_ID_ONBOARD_COMPUTER and (self.state.sysid is None or tsys in (0, self.state.sysid))

    def _param_request(self, link: Link, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        payload = frames.full_payload(frame, header)
        reply = self.params.handle(header.msgid, payload, self.state.sysid, signing.authenticated(link, frame))
        for msgid, p in reply.messages:
            self.component.to_gcs(msgid, p)
        for severity, text in reply.statustexts:
            self.component.statustext(text, severity)
        if self._addressed_to_me(*request_target(header.msgid, payload)):
            self.record_consumed(frame)
            return None
        return frame

    def _command(self, link: Link, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        cmd = decode_command(header.msgid, frames.full_payload(frame, header), (header.sysid, header.compid))
        if not self._addressed_to_me(cmd.target_system, cmd.target_component):
            return frame
        self.record_consumed(frame)
        send = None
        if cmd.command != REQUEST_MESSAGE:
            result = MAV_RESULT_UNSUPPORTED
        else:
            msgid = cmd.params[0]
            if math.isfinite(msgid) and self.component.sysid is not None:   # nothing is sent before the vehicle
                send = self.requestable.get(int(msgid))
            result = MAV_RESULT_ACCEPTED if send is not None else MAV_RESULT_DENIED
        self.component.command_ack(cmd.command, result, cmd.requester)
        if send is not None:
            send()
        return None

    def _ftp(self, link: Link, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        if self.component.ftp_nak(frames.full_payload(frame, header), (header.sysid, header.compid)):
            self.record_consumed(frame)
            return None
        return frame
