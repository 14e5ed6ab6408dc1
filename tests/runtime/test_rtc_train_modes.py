"""Modes rtc_train and vlash_rtc_train: RTC's timing, the d pending actions handed to the
policy as a clean prefix (exactly the actions the robot executes meanwhile, aligned as
RTC's frozen prefix), the rolled-forward state for vlash_rtc_train, refusal of a policy
that cannot take a prefix, and the prefix through the process worker and the wire."""

import time

import numpy as np
import pytest

from vlash.core import features
from vlash.runtime import wire
from vlash.runtime.clock import SimClock
from vlash.runtime.engine import Engine, EngineConfig
from vlash.runtime.interfaces import InferenceRequest, PolicySpec, RTCGuidance
from vlash.runtime.workers import ProcessWorker, SimulatedDelayWorker

from .helpers import CounterRobot, EchoPolicy


class PrefixEcho(EchoPolicy):
    """EchoPolicy that takes a prefix: its chunk starts with the prefix it was handed (as a
    prefix-conditioned flow policy's does). Picklable, its own factory."""

    supports_prefix = True

    def __init__(self, unit: bool = False, **kw):
        super().__init__(**kw)
        self.unit = unit

    def __call__(self):
        return self

    def infer(self, observation, rtc=None):
        chunk = super().infer(observation, rtc)
        if self.unit:  # every action +1: the state after k executed actions is k
            chunk = np.ones_like(chunk)
        if rtc is not None and rtc.use == "prefix":
            p = rtc.prefix
            chunk[:, : p.shape[1]] = p
        return chunk


def run(mode, policy, *, delay=2, k=4, ticks=12, **cfg):
    robot = CounterRobot()
    eng = Engine(
        robot,
        SimulatedDelayWorker(policy, delay),
        EngineConfig(mode=mode, execution_horizon=k, **cfg),
        SimClock(),
    )
    return eng.run(ticks), policy, robot


@pytest.mark.parametrize("mode", ["rtc_train", "vlash_rtc_train"])
def test_timeline_is_rtcs_and_the_prefix_is_exactly_the_pending_actions(mode):
    tl, pol, robot = run(mode, PrefixEcho())
    assert tl.executed() == run("rtc", PrefixEcho())[0].executed()
    assert pol.calls[0][1] is None  # no previous chunk yet
    for n, rec in enumerate(tl.inferences[1:], start=1):
        g = pol.calls[n][1]
        assert g.use == "prefix" and (g.delay, g.execution_horizon, g.num_valid) == (2, 4, 4)
        # aligned like RTC's frozen prefix: index i = the action executed i ticks after the
        # inference started; the d = 2 prefix is what the robot executes while it runs
        sent = np.stack(robot.sent[rec.start_tick : rec.start_tick + g.delay], axis=1)
        np.testing.assert_array_equal(g.prefix, sent)
        np.testing.assert_array_equal(g.prefix[0, :, 0], [100 * (n - 1) + 4, 100 * (n - 1) + 5])
    np.testing.assert_array_equal(pol.calls[1][1].prev_actions[0, :, 0], [4, 5, 6, 7, 0, 0, 0, 0])


def test_rtc_train_conditions_on_the_current_state_vlash_rtc_train_on_the_rolled_one():
    tl_r, pol_r, _ = run("rtc_train", PrefixEcho(unit=True))
    tl_v, pol_v, _ = run("vlash_rtc_train", PrefixEcho(unit=True))
    assert [float(s[0, 0]) for s, _ in pol_r.calls] == [0.0, 2.0, 6.0]  # as naive / rtc
    assert [float(s[0, 0]) for s, _ in pol_v.calls] == [0.0, 4.0, 8.0]  # as vlash
    states = tl_v.state_array()[:, 0, 0]
    for rec in tl_v.inferences[1:]:
        # the rolled-forward state is the robot's state after the d pending actions
        assert rec.pending == 2 and states[rec.start_tick + 2] == rec.conditioned_state[0, 0]
        assert rec.observed_state[0, 0] == states[rec.start_tick]
    assert [r.pending for r in tl_r.inferences] == [0, 0, 0]


def test_zero_delay_hands_an_empty_prefix():
    tl, pol, _ = run("rtc_train", PrefixEcho(), delay=0, ticks=9)
    assert tl.executed() == run("naive", PrefixEcho(), delay=0, ticks=9)[0].executed()
    assert all(g is None or (g.delay == 0 and g.prefix.shape[1] == 0) for _, g in pol.calls)


def test_a_policy_without_prefix_support_is_refused_at_start():
    for mode in ("rtc_train", "vlash_rtc_train"):
        with pytest.raises(ValueError, match="supports_prefix"):
            run(mode, EchoPolicy())
    assert (
        PolicySpec.of(PrefixEcho()).supports_prefix
        and not PolicySpec.of(EchoPolicy()).supports_prefix
    )


@pytest.mark.parametrize("mode", ["rtc", "rtc_train", "vlash_rtc_train"])
def test_quantized_prefix_is_handed_in_the_policys_own_steps(mode):
    """q = 2: the robot executes macro-actions (pairs of policy actions summed); the policy
    gets the pending ones back as policy steps, delay and K scaled by q, and those steps
    requantized are exactly what the robot executes during the inference."""
    tl, pol, robot = run(mode, PrefixEcho(), delay=1, k=2, ticks=10, quantization=2.0)
    guided = [(rec, g) for rec, (_, g) in zip(tl.inferences, pol.calls, strict=True) if g]
    assert guided
    for rec, g in guided:
        assert (g.delay, g.execution_horizon, g.num_valid) == (2, 4, 4)
        assert g.prev_actions.shape == (1, 8, 1)
        sent = np.stack(robot.sent[rec.start_tick : rec.start_tick + 1], axis=1)
        pending = g.prev_actions[:, :2]  # the frozen prefix, 2 policy steps = 1 macro-action
        np.testing.assert_allclose(pending.sum(axis=1, keepdims=True), sent)
    # the first guided call: chunk 0 = 0..7 -> macro-actions 1, 5, 9, 13; after 2 executed,
    # the pending ones (9, 13) back in policy steps as their halves
    np.testing.assert_allclose(guided[0][1].prev_actions[0, :4, 0], [4.5, 4.5, 6.5, 6.5])


def _guide() -> RTCGuidance:
    prev = np.random.default_rng(0).normal(size=(1, 8, 1))
    return RTCGuidance(prev, num_valid=6, delay=3, execution_horizon=4, use="prefix")


def test_wire_carries_the_use_field():
    req = InferenceRequest(4, 9, {features.STATE: np.zeros((1, 1), np.float32)}, _guide())
    back = wire.decode_request(wire.unpackb(wire.packb(wire.encode_request(req))))
    assert back.rtc is not None and back.rtc.use == "prefix"
    np.testing.assert_array_equal(back.rtc.prev_actions, req.rtc.prev_actions)
    legacy = wire.encode_request(req)
    del legacy["vlash"]["rtc"]["use"]  # a client from before the field: guidance
    assert wire.decode_request(legacy).rtc.use == "guidance"
    bad = wire.encode_request(req)
    bad["vlash"]["rtc"]["use"] = "inpaint"
    with pytest.raises(wire.ProtocolError):
        wire.decode_request(bad)


def test_process_worker_passes_the_prefix():
    worker = ProcessWorker(PrefixEcho(), num_threads=None)
    try:
        assert worker.spec.supports_prefix
        g = _guide()
        worker.submit(InferenceRequest(0, 0, {features.STATE: np.zeros((1, 1))}, g))
        deadline = time.perf_counter() + 30
        while not (res := worker.poll(0)) and time.perf_counter() < deadline:
            time.sleep(0.01)
        assert res and res[0].error is None
        np.testing.assert_array_equal(res[0].chunk[:, :3], g.prev_actions[:, :3])
        assert res[0].chunk[0, 3, 0] == 3.0  # EchoPolicy's index 3 of chunk 0: not a prefix
    finally:
        worker.close()


def test_remote_worker_passes_the_prefix_and_reports_support():
    from vlash.core.action_space import ActionSpace
    from vlash.runtime.remote import RemoteWorker
    from vlash.runtime.server import PolicyServer

    meta = {
        "path": "test",
        "policy_type": "echo",
        "horizon": 8,
        "supports_rtc": True,
        "supports_prefix": True,
        "action_space": wire.action_space_to_json(ActionSpace.delta(1)),
        "trained_offsets": [0],
        "config": {"type": "echo"},
    }
    srv = PolicyServer(PrefixEcho(), meta).start()
    remote = RemoteWorker(f"127.0.0.1:{srv.port}")
    try:
        assert remote.spec.supports_prefix
        g = _guide()
        remote.submit(InferenceRequest(0, 0, {features.STATE: np.zeros((1, 1), np.float32)}, g))
        deadline = time.perf_counter() + 10
        while not (res := remote.poll(0)) and time.perf_counter() < deadline:
            time.sleep(0.005)
        assert res and res[0].error is None
        np.testing.assert_allclose(res[0].chunk[:, :3], g.prev_actions[:, :3], rtol=1e-6)
        assert res[0].chunk[0, 3, 0] == 3.0
    finally:
        remote.close()
        srv.stop()
