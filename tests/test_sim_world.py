"""The simulated world: link latency/jitter/loss, sensor noise, gusts; the config section; the running simulator."""

from __future__ import annotations

import dataclasses
import math
import random
import statistics
from pathlib import Path

import pytest
import yaml

from sim_vehicle.model import DEFAULT_CONFIG_PATH, BicopterModel, load_sim_config
from sim_vehicle.world import (CLIP_SIGMA, DelayLine, ImpairedEndpoint, SensorNoise, VerticalGust,
                               WorldConfig)


def test_config_section_defaults_to_the_ideal_world():
    world = load_sim_config().world
    assert world == WorldConfig()
    assert not (world.impairs_link or world.noisy or world.windy)
    with pytest.raises(ValueError, match="unknown keys"):
        WorldConfig.from_dict({"telemetry_latency": 0.1})
    for bad in ({"telemetry_loss": 1.0}, {"gust_mps": -1.0}, {"gust_correlation_s": 0.0}, {"seed": 1.5},
                {"height_noise_m": math.nan}):
        with pytest.raises(ValueError):
            WorldConfig(**bad)


def test_a_file_without_the_world_section_still_loads(tmp_path: Path):
    data = yaml.safe_load(DEFAULT_CONFIG_PATH.read_text())
    del data["world"]
    path = tmp_path / "old.yaml"
    path.write_text(yaml.safe_dump(data))
    assert load_sim_config(path).world == WorldConfig()
    data["world"] = {"telemetry_latency_s": 0.1, "bogus": 1}
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ValueError, match="bogus"):
        load_sim_config(path)


def test_delay_line_bounds_order_and_loss():
    line = DelayLine(0.08, 0.04, 0.2, random.Random(5))
    delivered = []
    for k in range(5000):
        t = 0.02 * k
        line.push(t, t)
        delivered += [(t, sent) for sent in line.pop_due(t)]
    assert 0.17 < line.lost / line.sent < 0.23
    sent_times = [s for _, s in delivered]
    assert sent_times == sorted(sent_times)  # never reordered
    delays = [t - s for t, s in delivered]
    assert min(delays) >= 0.08 - 1e-12 and max(delays) <= 0.08 + 0.04 + 0.02 + 1e-9  # + one pop period
    assert _losses(5) == _losses(5) != _losses(6)  # reproducible from the seed


def _losses(seed: int) -> list[bool]:
    line = DelayLine(0.08, 0.04, 0.2, random.Random(seed))
    return [line.push(0.02 * k, k) for k in range(100)]


def test_sensor_noise_statistics_clip_and_correlation():
    world = WorldConfig(height_noise_m=0.05, vertical_speed_noise_mps=0.1, attitude_noise_rad=0.01,
                        noise_correlation_s=0.2)
    noise = SensorNoise(world, random.Random(1))
    state = tuple(float(i) for i in range(12))
    errors = [noise.reported(state, 0.02 * k) for k in range(20000)]
    dz = [e[2] - 2.0 for e in errors]
    dvz = [e[5] - 5.0 for e in errors]
    assert statistics.pstdev(dz) == pytest.approx(0.05, rel=0.15)
    assert statistics.pstdev(dvz) == pytest.approx(0.1, rel=0.15)
    assert max(abs(v) for v in dz) <= CLIP_SIGMA * 0.05 + 1e-12
    assert all(e[0] == 0.0 and e[3] == 3.0 for e in errors[:100])  # x, vx untouched
    lag1 = statistics.correlation(dz[:-1], dz[1:])
    assert lag1 == pytest.approx(math.exp(-0.02 / 0.2), abs=0.05)
    white = SensorNoise(WorldConfig(height_noise_m=0.05), random.Random(2))
    wz = [white.reported(state, 0.02 * k)[2] for k in range(5000)]
    assert abs(statistics.correlation(wz[:-1], wz[1:])) < 0.05


def test_gust_statistics():
    gust = VerticalGust(WorldConfig(updraft_mps=2.0, gust_mps=0.5, gust_correlation_s=1.0), random.Random(3))
    winds = [gust.wind_ned(0.001) for _ in range(200000)]
    wz = [w[2] for w in winds]
    assert all(w[0] == 0.0 and w[1] == 0.0 for w in winds[:100])
    assert statistics.fmean(wz) == pytest.approx(-2.0, abs=0.15)  # an updraft is NED up (negative)
    assert statistics.pstdev(wz) == pytest.approx(0.5, rel=0.25)
    assert max(wz) <= -2.0 + CLIP_SIGMA * 0.5 + 1e-12 and min(wz) >= -2.0 - CLIP_SIGMA * 0.5 - 1e-12


def test_model_ambient_wind_is_the_step_wind():
    params = load_sim_config().params
    start = [0, 0, -5.0, 0.3, 0, 0, 0, 0, 0, 0, 0, 0]
    a, b = BicopterModel(params, start), BicopterModel(params, start)
    a.wind_ned = (0.0, 0.0, -3.0)
    for _ in range(200):
        a.step_floats(params.u_hover, 0.0, 0.0, 0.0, 0.001)
        b.step_floats(params.u_hover, 0.0, 0.0, 0.0, 0.001, 0.0, 0.0, -3.0)
    assert a.state_tuple == b.state_tuple
    assert a.state_tuple[5] < -0.05  # the updraft lifted it


class _FakeEndpoint:
    spec = "fake"

    def __init__(self) -> None:
        self.peers: dict = {("127.0.0.1", 1): 0.0}
        self.sent: list[tuple[float, bytes]] = []
        self.inbox: list[tuple[bytes, tuple[str, int]]] = []
        self.clock = 0.0

    def fileno(self) -> int:
        return -1

    def receive(self):
        out, self.inbox = self.inbox, []
        return out

    def send(self, frame: bytes) -> None:
        self.sent.append((self.clock, frame))

    def close(self) -> None:
        pass


def test_impaired_endpoint_delays_both_directions():
    inner = _FakeEndpoint()
    world = WorldConfig(telemetry_latency_s=0.1, command_latency_s=0.05)
    link = ImpairedEndpoint(inner, world, random.Random(0), clock=lambda: inner.clock)
    link.send(b"telemetry")
    assert inner.sent == []
    inner.inbox.append((b"command", ("127.0.0.1", 1)))
    assert link.receive() == [] and link.input_pending
    inner.clock = 0.05
    assert link.receive() == [(b"command", ("127.0.0.1", 1))] and not link.input_pending
    link.service()
    assert inner.sent == []
    inner.clock = 0.1
    link.service()
    assert inner.sent == [(0.1, b"telemetry")]
    assert link.peers is inner.peers and link.spec == "fake"


@pytest.mark.world
def test_running_simulator_delays_and_noises_its_telemetry():
    """The simulated vehicle with a world, in the lockstep world (World(gateway=None), virtual time): TIMESYNC
    answers come back >= 2 x 0.1 s later; the resting vehicle's reported height is noisy while the truth
    stays 0."""
    from altguard_tools.lockstep import World

    base = load_sim_config()
    sim = dataclasses.replace(base, world=dataclasses.replace(
        base.world, telemetry_latency_s=0.1, command_latency_s=0.1, height_noise_m=0.02, seed=7))
    with World(gateway=None, sim=sim) as world:
        client = world.client()
        client.wait_for_vehicle(20.0)
        rtts = []
        for _ in range(3):
            sent = client.now()
            client.mav.timesync_send(0, int(sent * 1e9))
            client.wait(lambda: [m for t, m in client.received if m.get_type() == "TIMESYNC"
                                 and m.ts1 == int(sent * 1e9)], 3.0, "the TIMESYNC answer")
            rtts.append(client.now() - sent)
        assert len(rtts) == 3 and min(rtts) >= 0.2 and max(rtts) < 0.6
        t0 = client.now()
        client.wait(lambda: len(client.messages_since(t0, "LOCAL_POSITION_NED")) >= 40, 10.0,
                    "40 LOCAL_POSITION_NED")
        heights = [-m.z for m in client.messages_since(t0, "LOCAL_POSITION_NED")]
        assert 0.01 < statistics.pstdev(heights) < 0.04 and max(abs(h) for h in heights) <= 0.06 + 1e-6
        assert abs(world.peak_m) < 1e-3                     # the truth: resting on the ground


@pytest.mark.parametrize("impl", ["compiled", "inline"])
def test_the_gauss_markov_steps_written_out_equal_random_gauss_bit_for_bit(impl: str):
    """`_GaussMarkov.advance` compiled (sim_vehicle/_cstep.c `gauss_markov`) and with CPython's gauss written
    out give the values, and leave the generator in the state, that `rng.gauss(0.0, 1.0)` gives: the same
    draws in the same order, other draws of the shared generator between them (its cached second draw
    included), correlated and white, clipped or not."""
    from sim_vehicle import world as w
    if impl == "compiled" and w.GAUSS_MARKOV_IMPL != "compiled":
        pytest.skip("the compiled Gauss-Markov step is not built (or ALTGUARD_SIM_STEP=python)")
    if not w._GAUSS_INLINE:
        pytest.skip("this Python's random.gauss is not the one written out")
    for sigma, tau in ((0.3, 0.5), (1.0, 0.0), (2.0, 1e-4), (0.05, 30.0)):
        fast_rng, ref_rng = random.Random(41), random.Random(41)
        fast, ref = w._GaussMarkov(sigma, tau, fast_rng), w._GaussMarkov(sigma, tau, ref_rng)
        fast._compiled = impl == "compiled"
        fast._plain_rng = True
        ref._compiled = ref._plain_rng = False               # `rng.gauss`, the reference
        for k in range(6000):
            dt = (0.001, 0.02, 0.0, 0.25)[k % 4]
            assert fast.advance(dt).hex() == ref.advance(dt).hex(), (sigma, tau, k)
            if k % 7 == 0:                                   # the generator is shared (the link, the noise)
                assert fast_rng.random() == ref_rng.random()
            if k % 11 == 0:
                assert fast_rng.gauss(0.0, 1.0) == ref_rng.gauss(0.0, 1.0)
        assert fast_rng.getstate() == ref_rng.getstate() and fast_rng.gauss_next == ref_rng.gauss_next
