"""`Client.unread_msgids`: messages the user never asks for are neither decoded nor kept (the campaign's
clients skip half of what they hear, `campaign.UNREAD_MESSAGES`), everything else is kept as before."""

from __future__ import annotations

from altguard_tools import campaign
from altguard_tools.client import Client, mavlink


class Wire:
    """A transport holding datagrams to read."""

    def __init__(self) -> None:
        self.inbox: list[bytes] = []

    def write(self, data: bytes) -> None:
        pass

    def read(self) -> list[bytes]:
        out, self.inbox = self.inbox, []
        return out

    def close(self) -> None:
        pass


class Clock:
    def now(self) -> float:
        return 5.0

    def idle(self) -> None:
        pass


def frames() -> list[bytes]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return [bytes(m.pack(mav)) for m in (
        mav.attitude_encode(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
        mav.local_position_ned_encode(10, 1.0, 2.0, -8.5, 0.0, 0.0, -0.2),
        mav.attitude_quaternion_encode(10, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        mav.heartbeat_encode(2, 12, 0, 0, 4),
        mav.global_position_int_encode(10, 0, 0, 0, 8500, 0, 0, 0, 0),
    )]


def heard(unread: frozenset[int]) -> Client:
    wire = Wire()
    c = Client(wire, Clock())
    c.unread_msgids = unread
    wire.inbox = frames() + [frames()[0] + frames()[1]]    # and one datagram of two frames: decoded whole
    c.pump()
    return c


def test_unread_messages_are_skipped_and_the_rest_kept_alike() -> None:
    every = heard(frozenset())
    some = heard(campaign.UNREAD_MESSAGES)
    assert sorted(every.latest) == ["ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "HEARTBEAT",
                                    "LOCAL_POSITION_NED"]
    assert sorted(some.latest) == ["ATTITUDE", "HEARTBEAT", "LOCAL_POSITION_NED"]   # ATTITUDE: the pair
    assert [m.get_type() for _, m in some.received] == ["LOCAL_POSITION_NED", "HEARTBEAT", "ATTITUDE",
                                                         "LOCAL_POSITION_NED"]
    kept = [(t, m.to_dict()) for t, m in every.received if m.get_msgId() not in campaign.UNREAD_MESSAGES]
    assert [(t, m.to_dict()) for t, m in some.received if m.get_type() != "ATTITUDE"] == \
        [k for k in kept if k[1]["mavpackettype"] != "ATTITUDE"]
    assert some.height() == every.height() == 8.5


def test_what_the_client_waits_on_is_never_unread() -> None:
    """The messages the client's calls read (the vehicle's presence, mode and height, acks, missions,
    parameters, texts) stay decoded in the campaign's clients."""
    read = {"HEARTBEAT", "LOCAL_POSITION_NED", "COMMAND_ACK", "MISSION_ACK", "MISSION_REQUEST_INT",
            "MISSION_REQUEST", "PARAM_VALUE", "STATUSTEXT"}
    assert not read & {mavlink.mavlink_map[i].msgname for i in campaign.UNREAD_MESSAGES}
