"""The PARAM protocol server of the gateway's component, with the parameter authority (see gateway.params)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from gateway.mavlink import messages
from gateway.mavlink.param_value import MAV_PARAM_TYPE_REAL32, decimal_short, decode_set_value, float32, param_id
from gateway.params.overrides import apply_changes, read_overrides, split_overrides, write_overrides
from gateway.params.table import _BY_NAME, PARAMS, config_value, relaxations, relaxed_text
from gateway.safety.checks import ConfigError

if TYPE_CHECKING:
    from gateway.config import GatewayConfig

#: The PARAM requests the server answers.
HANDLED_MSGIDS = (messages.PARAM_REQUEST_READ, messages.PARAM_REQUEST_LIST, messages.PARAM_SET)



RELAXED_ANNOUNCE_PERIOD_S = 60.0
MAX_TEXT = 480                     # characters of one reply STATUSTEXT (sent in chunks clients reassemble)


@dataclass
class ParamReply:
    """What the integrator sends after `ParamServer.handle`.

    messages: (msgid, payload) to wrap in a frame from the gateway's component and send to every GCS.
    statustexts: (severity, text) to send as STATUSTEXT, each text at most MAX_TEXT characters (the
    component sends a longer text in chunks that clients reassemble).
    """

    messages: list[tuple[int, bytes]] = field(default_factory=list)
    statustexts: list[tuple[int, str]] = field(default_factory=list)


class ParamServer:
    """PARAM protocol for the gateway's settings, with the parameter authority (module docstring).

    config_getter: returns the GatewayConfig in force; its `floor` (or, without one, that config itself
    at construction) is the config file the relaxations are judged against. config_setter: called with
    the new GatewayConfig after an accepted set (it must apply it live and not raise). persist_path: YAML
    overrides file rewritten after each accepted set (None: not persisted); keys already in that file stay
    in it, except those `load_overrides` ignored and those whose value now relaxes the config file.
    compid: the gateway's component id.

    Counters: sets_accepted, sets_rejected (invalid values), sets_refused (relaxing sets the config's
    `params.relax` does not allow from that link).
    """

    def __init__(self, config_getter: Callable[[], GatewayConfig],
                 config_setter: Callable[[GatewayConfig], None],
                 persist_path: str | Path | None,
                 compid: int = messages.MAV_COMP_ID_ONBOARD_COMPUTER) -> None:
        self.get_config = config_getter
        self.set_config = config_setter
        self.persist_path = Path(persist_path) if persist_path is not None else None
        self.compid = compid
        self.sets_accepted = 0
        self.sets_rejected = 0
        self.sets_refused = 0
        config = config_getter()
        self.floor: GatewayConfig = config.floor or config
        self._persisted_keys: set[str] = set()
        self._ignored: dict[str, str] = {}
        if self.persist_path is not None:
            try:
                kept, self._ignored = split_overrides(self.floor, read_overrides(self.persist_path))
                self._persisted_keys = set(kept)
            except ConfigError:
                self._persisted_keys = set()     # load_overrides reports a bad file at start

    # -------------------------------------------------------------------- relaxed state

    @property
    def relaxed(self) -> tuple[str, ...]:
        """Names of the parameters whose value in force relaxes the config file's (empty: none)."""
        return tuple(p.name for p in relaxations(self.floor, self.get_config()))

    @property
    def relaxed_status(self) -> str:
        """For the status line: 'RELAXED AG_CEIL_H 20 (file 10), ...', or '' while nothing is relaxed."""
        text = relaxed_text(self.floor, self.get_config())
        return f"RELAXED {text}" if text else ""

    def status(self) -> str:
        """The status-line part: 'params set 2 bad 1 refused 3', then `relaxed_status` when relaxed."""
        relaxed = self.relaxed_status
        return (f"params set {self.sets_accepted} bad {self.sets_rejected} refused {self.sets_refused}"
                + (f" {relaxed}" if relaxed else ""))

    def announcement(self) -> ParamReply:
        """The relaxed state as a STATUSTEXT WARNING (nothing while no limit is relaxed): to send at start
        and every RELAXED_ANNOUNCE_PERIOD_S."""
        reply = ParamReply()
        text = relaxed_text(self.floor, self.get_config())
        if text:
            self._text(reply, messages.SEVERITY_WARNING, f"limits relaxed: {text}")
        return reply

    def start_reply(self) -> ParamReply:
        """What to say at start: each persisted override that was ignored (WARNING), then `announcement`."""
        reply = ParamReply()
        for key, why in self._ignored.items():
            self._text(reply, messages.SEVERITY_WARNING, f"param file: ignored {key}: {why}")
        later = self.announcement()
        reply.statustexts.extend(later.statustexts)
        return reply

    # -------------------------------------------------------------------- PARAM protocol

    def value_payload(self, index: int, config: GatewayConfig | None = None) -> bytes:
        """PARAM_VALUE payload of parameter `index` (from `config`, default the one in force)."""
        spec = PARAMS[index]
        cfg = self.get_config() if config is None else config
        v = float32(spec.to_param(config_value(cfg, spec.key)))
        return messages.pack(messages.PARAM_VALUE, {"param_value": v, "param_count": len(PARAMS), "param_index": index,
                                               "param_id": spec.name.encode("ascii"),
                                               "param_type": MAV_PARAM_TYPE_REAL32})

    def all_values(self) -> list[tuple[int, bytes]]:
        """PARAM_VALUE (msgid, payload) of every parameter in index order (the answer to a list request)."""
        cfg = self.get_config()
        return [(messages.PARAM_VALUE, self.value_payload(i, cfg)) for i in range(len(PARAMS))]

    def handle(self, msgid: int, payload: bytes, own_sysid: int | None, authenticated: bool = False) -> ParamReply:
        """Answer one PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET payload (wire bytes; v2 zero
        truncation may be undone or not). `own_sysid`: the gateway's system id (None: not known yet,
        accept any target). `authenticated`: the frame came signed over an authenticated link (it may
        relax a limit under `params.relax: signed`). Anything else, or a request not addressed to this
        component: empty reply."""
        reply = ParamReply()
        if msgid not in HANDLED_MSGIDS:
            return reply
        m = messages.unpack(msgid, bytes(payload))
        if not self._ours(m["target_system"], m["target_component"], own_sysid):
            return reply
        if msgid == messages.PARAM_REQUEST_LIST:
            reply.messages = self.all_values()
        elif msgid == messages.PARAM_REQUEST_READ:
            index = m["param_index"]
            i = _BY_NAME.get(param_id(m["param_id"])) if index == -1 else index
            if i is not None and 0 <= i < len(PARAMS):
                reply.messages.append((messages.PARAM_VALUE, self.value_payload(i)))
        else:
            i = _BY_NAME.get(param_id(m["param_id"]))
            if i is not None:
                self._set(i, m["param_value"], m["param_type"], authenticated, reply)
        return reply

    # -------------------------------------------------------------------- internals

    def _ours(self, tsys: int, tcomp: int, own_sysid: int | None) -> bool:
        return (own_sysid is None or tsys in (0, own_sysid)) and tcomp in (0, self.compid)

    def _set(self, index: int, raw_value: float, ptype: int, authenticated: bool, reply: ParamReply) -> None:
        spec = PARAMS[index]
        old = self.get_config()
        if not math.isfinite(raw_value):
            self._reject(reply, index, old, f"{spec.name} rejected: not finite ({raw_value!r} as REAL32)")
            return
        value = decimal_short(decode_set_value(raw_value, ptype))
        try:
            new = apply_changes(old, {spec.key: spec.to_config(value)})
        except ConfigError as e:
            key = "" if e.key == spec.key else f"{e.key}: "
            self._reject(reply, index, old, f"{spec.name} {value:g} rejected: {key}{e.reason}")
            return
        before, after = config_value(old, spec.key), config_value(new, spec.key)
        if spec.relaxes(before, after):
            relax = old.params.relax
            if relax == "never" or (relax == "signed" and not authenticated):
                self.sets_refused += 1
                needs = "params.relax is never" if relax == "never" else "needs a signed link"
                self._text(reply, messages.SEVERITY_WARNING,
                           f"{spec.name} {value:g} refused: {spec.to_param(before):g} -> {value:g} relaxes safety; "
                           f"{needs}")
                reply.messages.append((messages.PARAM_VALUE, self.value_payload(index, old)))
                return
        self.sets_accepted += 1
        self.set_config(new)
        relaxes_file = spec.relaxes(config_value(self.floor, spec.key), after)
        if self.persist_path is not None:
            if relaxes_file:
                self._persisted_keys.discard(spec.key)
            else:
                self._persisted_keys.add(spec.key)
            try:
                write_overrides(self.persist_path, new, self._persisted_keys)
            except OSError as e:
                self._text(reply, messages.SEVERITY_WARNING, f"{spec.name} applied but not saved: {e.strerror or e}")
        if before != after:
            shown = f"{spec.name} = {spec.to_param(after):g}"
            if relaxes_file:
                file_value = spec.to_param(config_value(self.floor, spec.key))
                self._text(reply, messages.SEVERITY_WARNING, f"{shown}: RELAXED (file {file_value:g}), not saved")
            else:
                self._text(reply, messages.SEVERITY_INFO, shown)
        reply.messages.append((messages.PARAM_VALUE, self.value_payload(index, new)))

    def _reject(self, reply: ParamReply, index: int, old: GatewayConfig, text: str) -> None:
        self.sets_rejected += 1
        self._text(reply, messages.SEVERITY_WARNING, text)
        reply.messages.append((messages.PARAM_VALUE, self.value_payload(index, old)))

    def _text(self, reply: ParamReply, severity: int, text: str) -> None:
        reply.statustexts.append((severity, text if len(text) <= MAX_TEXT else text[:MAX_TEXT - 3] + "..."))


def request_target(msgid: int, payload: bytes) -> tuple[int, int]:
    """(target_system, target_component) of a PARAM_REQUEST_READ / _LIST / PARAM_SET payload (wire bytes)."""
    m = messages.unpack(msgid, bytes(payload))
    return m["target_system"], m["target_component"]
