"""The simulator's frame packer (sim_vehicle.mavlink_io.FramePacker) gives pymavlink's bytes: every message of
the dialect with random field values (zeros too: MAVLink 2 cuts trailing zeros), and what a flying vehicle
streams."""

from __future__ import annotations

import random

import pytest

from sim_vehicle.mavlink_io import FramePacker, mavlink

INT_RANGES = {"int8_t": (-128, 127), "uint8_t": (0, 255), "int16_t": (-32768, 32767), "uint16_t": (0, 65535),
              "int32_t": (-2**31, 2**31 - 1), "uint32_t": (0, 2**32 - 1), "int64_t": (-2**63, 2**63 - 1),
              "uint64_t": (0, 2**64 - 1), "uint8_t_mavlink_version": (0, 255)}


def _value(rng: random.Random, kind: str, length: int) -> object:
    if kind == "char":
        return bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, length + 1))) if length else b"x"
    def one() -> object:
        if rng.random() < 0.3:
            return 0 if kind in INT_RANGES else 0.0
        if kind in ("float", "double"):
            return rng.uniform(-1e4, 1e4)
        lo, hi = INT_RANGES[kind]
        return rng.randint(lo, hi)
    return [one() for _ in range(length)] if length else one()


@pytest.mark.parametrize("seed", range(3))
def test_every_message_packs_to_pymavlinks_bytes(seed: int) -> None:
    rng = random.Random(seed)
    packer = FramePacker()
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    checked = 0
    for cls in mavlink.mavlink_map.values():
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))      # wire order
        kinds = {n: (kind, lengths[n]) for n, kind in zip(cls.fieldnames, cls.fieldtypes)}   # declaration order
        for trial in range(4):
            args = [_value(rng, *kinds[name]) if trial else
                    _value(random.Random(0), kinds[name][0], kinds[name][1]) for name in cls.fieldnames]
            if trial == 3:                                   # all zeros: one payload byte is kept
                args = [b"" if kinds[n][0] == "char" else [0] * kinds[n][1] if kinds[n][1] else 0
                        for n in cls.fieldnames]
            msg = cls(*args)
            mav.seq = rng.randrange(256)
            mav.srcSystem, mav.srcComponent = rng.randrange(1, 256), rng.randrange(256)
            assert packer.pack(msg, mav.seq, mav.srcSystem, mav.srcComponent) == msg.pack(mav), cls.msgname
            checked += 1
    assert checked >= 4 * 200
