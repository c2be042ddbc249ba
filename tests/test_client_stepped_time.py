"""`altguard_tools.client.SteppedTime`: the machine's clock in the harness's rounds (the over-UDP share's
clients), on a fake clock: every round is `interval` of the clock, whatever the round's own work costs."""

from __future__ import annotations

import pytest

from altguard_tools import client as client_mod
from altguard_tools.client import RealTime, SteppedTime


class FakeClock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t
        self.sleeps: list[float] = []

    def monotonic(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        assert s >= 0.0
        self.sleeps.append(s)
        self.t += s + 0.0003                 # a wake-up a little late, as the kernel's


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> FakeClock:
    fake = FakeClock()
    monkeypatch.setattr(client_mod.time, "monotonic", fake.monotonic)
    monkeypatch.setattr(client_mod.time, "sleep", fake.sleep)
    return fake


def test_rounds_are_whole_intervals_of_the_clock_whatever_the_work(clock: FakeClock) -> None:
    pacer = SteppedTime(0.005)
    assert pacer.now() == 100.0
    for k in range(1, 50):
        clock.t += 0.002                      # the round's own work
        assert pacer.now() == pytest.approx(100.0 + (k - 1) * 0.005)   # constant within the round
        pacer.idle()
        assert pacer.now() == pytest.approx(100.0 + k * 0.005)
        assert clock.t == pytest.approx(pacer.now() + 0.0003)          # woke at the round's time


def test_an_overrun_round_skips_to_the_latest_round_begun(clock: FakeClock) -> None:
    pacer = SteppedTime(0.005)
    clock.t += 0.0173                         # a round that took 17.3 ms (a stall)
    pacer.idle()
    assert pacer.now() == pytest.approx(100.015)
    assert clock.sleeps == []
    pacer.idle()
    assert pacer.now() == pytest.approx(100.020)


def _stream_sends(pacer: object, clock: FakeClock, work_s: float, rounds: int) -> list[float]:
    """When a client's stream (period 12 ms) sends, as the pacer's times, with `work_s` per round."""
    c = client_mod.Client.__new__(client_mod.Client)
    c.pacer = pacer                          # type: ignore[assignment]
    c._last_setpoint = float("-inf")
    sent: list[float] = []
    tick = c.stream(lambda: sent.append(round(c.now() - 100.0, 6)), 0.012)
    for _ in range(rounds):
        tick()
        clock.t += work_s
        pacer.idle()                         # type: ignore[attr-defined]
    return sent


def test_a_stream_keeps_the_harness_schedule(clock: FakeClock) -> None:
    """On SteppedTime a stream sends on the same rounds as in the harness (each round exactly 5 ms): every
    15 ms for a 12 ms period; on RealTime every round lasts its work and the late wake-up longer, and the
    stream's schedule moves off the harness's."""
    stepped = _stream_sends(SteppedTime(0.005), clock, 0.0015, 40)
    assert stepped[:6] == pytest.approx([0.0, 0.015, 0.030, 0.045, 0.060, 0.075])
    assert len(stepped) == 14
    clock.t = 100.0
    real = _stream_sends(RealTime(0.005), clock, 0.0015, 40)
    assert abs((real[5] - real[0]) - 0.075) > 0.005   # off the harness's schedule by more than a round
