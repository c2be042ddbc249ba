"""GCS requests to the gateway's own component (the vehicle's sysid, component 191): answered, not forwarded.

Router guards that run before the guard runner's:

* PARAM_REQUEST_LIST/READ and PARAM_SET (`gateway.params`): answered; addressed to (sysid, 191) they are
  NOT forwarded; with target component 0 (broadcast) they are answered AND forwarded (then judged like any
  other frame by the runner). An accepted set is applied live and persisted by the `ParamServer`; whether
  the frame was signed (`signing.authenticated`) decides whether it may relax a limit (`params.relax`).
* MAVLink-FTP addressed to 191: NAKed (the gateway has no file system to offer), not forwarded.

Every frame kept from the vehicle still goes to `record_consumed` (the tlog).
"""

from __future__ import annotations

from typing import Callable

from gateway.component import MAV_COMP_ID_ONBOARD_COMPUTER, Component
from gateway.mavlink import frames, messages, signing
from gateway.mavlink.links import Link
from gateway.mavlink.router import Router
from gateway.params import HANDLED_MSGIDS as PARAM_MSGIDS, ParamServer, request_target
from gateway.vehicle.state import VehicleState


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

    def _param_request(self, link: Link, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        payload = frames.full_payload(frame, header)
        reply = self.params.handle(header.msgid, payload, self.state.sysid, signing.authenticated(link, frame))
        for msgid, p in reply.messages:
            self.component.to_gcs(msgid, p)
        for severity, text in reply.statustexts:
            self.component.statustext(text, severity)
        tsys, tcomp = request_target(header.msgid, payload)
        if tcomp == MAV_COMP_ID_ONBOARD_COMPUTER and (self.state.sysid is None or tsys in (0, self.state.sysid)):
            self.record_consumed(frame)
            return None
        return frame

    def _ftp(self, link: Link, header: frames.FrameHeader, frame: bytes) -> bytes | None:
        if self.component.ftp_nak(frames.full_payload(frame, header), (header.sysid, header.compid)):
            self.record_consumed(frame)
            return None
        return frame
