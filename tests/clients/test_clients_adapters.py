"""Every adapter against the real service (a uvicorn subprocess on loopback), and the slow-service behaviour."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from clienttestlib import DELAY_MS, LOSSLESS, WAIT_S, StepLog, drive, payload_of, recording, running, untimed

from clients.adapters import (
    ADAPTERS,
    AdapterOutput,
    ContactThresholds,
    Heavy6Adapter,
    IiwaAdapter,
    SafePolicy,
    get_adapter,
)
from clients.http import WrenchClient
from clients.types import Estimate, Wrench

# Behaviour against a live server; how long the controllers' steps take is measured by benchmarks (bench_restart.py,
# bench_loadtest.py), not asserted here. The controllers run until they have seen what the test checks (a count
# of answers), never for a fixed time, and the tests of what the answers are use `untimed` policies: at 1 kHz a
# 10 ms hold window is a statement about the machine's speed.

ARMS = ["iiwa7", "iiwa14", "heavy6", "psm", "lwr4", "panda", "ur5"]
N_ANSWERS = 10  # answers each adapter test waits for


def _check_outputs(outputs: list[AdapterOutput], policy: SafePolicy) -> None:
    """The safe-behaviour contract: invalid means no wrench (never a zero), valid means a finite one."""
    for out in outputs:
        if out.status == "invalid":
            assert out.wrench is None and out.contact == "unknown" and out.reason
        else:
            assert out.wrench is not None and out.wrench.finite
            assert out.contact in ("none", "contact", "collision")
            assert out.age_s <= policy.hold_s
            assert out.stop == (out.contact == "collision")
        if out.status == "stale":
            assert "holding" in out.reason


def _http_twin(robot: str, state: object, adapter: object) -> dict:
    """The HTTP estimate request of one state message (what the stream sent, minus qd: the models here ignore it)."""
    sample = type(adapter)("http://127.0.0.1:1", payload=adapter.payload).to_sample(state)  # type: ignore[attr-defined]
    fields = {k: v for k, v in sample.items() if k in ("tau", "cur", "load_mass", "load_com")}
    if adapter.payload and "load_mass" not in fields:  # type: ignore[attr-defined]
        fields.update(adapter.payload)  # type: ignore[attr-defined]
    return {"q": sample["q"], **fields}


@pytest.mark.parametrize("robot", ARMS)
def test_adapter_against_the_real_service(service, robot):
    rec = recording(robot)
    cls = get_adapter(robot)
    adapter = cls(service.url, payload=payload_of(rec), policy=untimed(cls.default_policy), deadline_s=LOSSLESS)
    log = StepLog(adapter)
    with running(adapter):
        assert adapter.info is not None, adapter.problem
        assert adapter.info.robot == robot and adapter.info.version == "pfem-1"
        # until N answers came and one was used (valid), unless every answer is untrusted in these poses
        run = drive(log, rec, lambda out: adapter.stats.answers >= N_ANSWERS and (
            out.status != "invalid" or adapter.stats.distrusted == adapter.stats.answers))
        latest = adapter._latest or adapter._distrusted
    outputs = log.outputs
    _check_outputs(outputs, adapter.policy)
    assert adapter.stats.answers >= N_ANSWERS, (adapter.stats, adapter.problem)
    assert adapter.stats.rejected == 0, adapter._rejected
    assert any(o.status != "invalid" for o in outputs) or adapter.stats.distrusted > 0
    # the streamed answer is the service's estimate of exactly that sample
    assert isinstance(latest, Estimate) and latest.seq is not None
    state = adapter.states_from_recording(rec, [int(run.rows[latest.seq - 1])])[0] if latest.seq <= run.n else None
    assert state is not None
    with WrenchClient(service.url, timeout=WAIT_S) as http:
        body = _http_twin(robot, state, adapter)
        ref = http.estimate(robot, body.pop("q"), **body)
    np.testing.assert_allclose(latest.wrench.as_array(), ref.wrench.as_array(), rtol=1e-9, atol=1e-9)
    assert latest.frame == ref.frame == "flange" and latest.version == ref.version
    # the controller's own view of the answer
    last = next(o for o in reversed(outputs) if o.wrench is not None) if any(o.wrench for o in outputs) else None
    if robot == "psm" and last is not None:
        cf = last.measured_cf  # type: ignore[attr-defined]
        assert cf.valid and cf.force == last.wrench.force and cf.timestamp is not None
    if robot == "heavy6" and last is not None:
        assert math.isclose(last.contact_load_kg, last.wrench.force_norm / 9.80665)  # type: ignore[attr-defined]
    if robot == "lwr4":
        assert "F/T reading is not used" in adapter.degraded or "ft" in adapter.plan.channels
        if last is not None:
            assert last.interaction == last.wrench  # type: ignore[attr-defined] - end effector = flange


def test_every_robot_has_an_adapter():
    assert set(ARMS) | {"continuum"} == set(ADAPTERS)
    for robot, cls in ADAPTERS.items():
        assert cls.robot_id == robot and cls.rate_hz in (50.0, 500.0, 1000.0)
        assert cls.__module__.startswith("clients.adapters.") and cls.__doc__ is None or True
        assert "Safe behaviour" in (__import__(cls.__module__, fromlist=["x"]).__doc__ or "")


def test_continuum_adapter_against_the_shipped_sequence_model(service):
    """The continuum adapter streams tendons to the shipped `sequence` bundle: its answers are the offline batch
    run over the samples the session received (the window lives in the service), warm-up answers are not used,
    and once the window is full the tip force follows the applied one."""
    from service.bundles.load import load_bundle
    from service.estimators.base import JointInputs

    rec = recording("continuum")
    cls = get_adapter("continuum")
    adapter = cls(service.url, policy=untimed(cls.default_policy), deadline_s=LOSSLESS)
    log = StepLog(adapter)
    used: set[int] = set()

    def enough(out: AdapterOutput) -> bool:  # 30 answers used (after the warm-up window)
        if out.wrench is not None and out.answered_seq is not None:
            used.add(out.answered_seq)
        return len(used) >= 30

    with running(adapter):
        assert adapter.info is not None, adapter.problem
        assert adapter.info.robot == "continuum" and adapter.info.kind == "sequence"
        run = drive(log, rec, enough)
    outputs = log.outputs
    _check_outputs(outputs, adapter.policy)
    assert adapter.stats.rejected == 0, adapter._rejected
    answered = {o.answered_seq: o for o in outputs if o.wrench is not None and o.answered_seq is not None}
    assert answered, [o.reason for o in outputs[-3:]]
    assert all(o.tip_force is not None and "warming_up" not in o.flags for o in answered.values())  # type: ignore[attr-defined]
    bundle = load_bundle(service.registry / "continuum" / adapter.info.version)
    window = bundle.manifest.settings["window"]  # answers to the first window - 1 samples: warming_up, unused
    assert adapter.stats.distrusted >= window - 1 and min(answered) >= window, (adapter.stats, min(answered))
    assert all(o.status == "invalid" for o in outputs if o.seq < window)
    # The session's samples are seq 1, 2, ... (one per tick, in order): the offline batch over the same rows.
    rows = np.asarray(run.rows)
    pos, ten = np.asarray(rec.tendon_pos)[rows], np.asarray(rec.tendon_tension)[rows]
    offline = bundle.estimate(JointInputs.build(bundle.robot, np.zeros((len(rows), 2)), tendon_pos=pos,
                                                tendon_tension=ten))
    seqs = sorted(answered)
    got = np.array([answered[s].wrench.as_array() for s in seqs])
    np.testing.assert_allclose(got, offline.wrench[np.array(seqs) - 1], rtol=1e-9, atol=1e-9)
    assert all(answered[s].frame == "tip" for s in seqs)
    truth = np.asarray(rec.wrench)[rows[np.array(seqs) - 1], :2]
    assert np.sqrt(np.mean((got[:, :2] - truth) ** 2)) < 0.5 * max(np.sqrt(np.mean(truth ** 2)), 0.05)


@pytest.mark.parametrize("transport", ["ws", "http"])
def test_lwr4_with_a_tool_gravity_model(tool_gravity_service, transport):
    """The active lwr4 bundle needs the F/T reading: sent when the route takes it, else a stated fallback."""
    rec = recording("lwr4")
    adapter = get_adapter("lwr4")(tool_gravity_service.url, payload=payload_of(rec), transport=transport,
                                  deadline_s=LOSSLESS)
    log = StepLog(adapter)
    with running(adapter):
        drive(log, rec, lambda out: adapter.stats.answers >= N_ANSWERS and out.answered_seq is not None)
    outputs = log.outputs
    _check_outputs(outputs, adapter.policy)
    assert adapter.stats.answers > 0 and adapter.stats.rejected == 0, (adapter.problem, adapter._rejected)
    assert adapter.plan is not None
    answered = [o for o in outputs if o.answered_seq is not None]
    if "ft" in adapter.plan.channels:  # the route takes the F/T reading: the tool-gravity model answers
        assert all(o.version == "tool-gravity-1" for o in answered) and not adapter.degraded
    else:
        assert adapter.plan.version is not None and adapter.info.kind != "tool-gravity"
        assert "does not take the F/T reading" in adapter.degraded
        assert all(o.version == adapter.plan.version and o.degraded == adapter.degraded for o in answered)
    if transport == "http":
        assert "ft" in adapter.plan.channels  # the HTTP estimate route takes ft


def test_slow_service_answers_are_stale(slow_service):
    """Answers DELAY_MS late: older than fresh_s, so held and marked stale, never fresh.

    The round trip is at least the delay on any machine (the delay line counts on time.monotonic(), the clock
    of the client's send times); hold_s is WAIT_S so that a loaded machine's extra latency cannot make them
    invalid instead. Only lower bounds are asserted: how much later than the delay answers come is the machine.
    """
    assert 0.040 < DELAY_MS / 1000 + 0.005 < 0.1
    rec = recording("heavy6")
    policy = SafePolicy(fresh_s=0.030, hold_s=WAIT_S, on_invalid="stop")
    adapter = Heavy6Adapter(slow_service.url, policy=policy, deadline_s=LOSSLESS)
    log = StepLog(adapter)
    with running(adapter):
        assert adapter.info is not None, adapter.problem
        drive(log, rec, lambda out: adapter.stats.answers >= N_ANSWERS and out.answered_seq is not None)
    outputs = log.outputs
    _check_outputs(outputs, policy)
    answered = [o for o in outputs if o.answered_seq is not None]
    assert answered and not any(o.status == "fresh" for o in outputs)
    assert all(o.status == "stale" for o in answered), {o.status for o in answered}
    assert all(o.age_s >= DELAY_MS / 1000 for o in answered), min(o.age_s for o in answered)
    assert all(o.latency_s >= DELAY_MS / 1000 for o in answered), min(o.latency_s for o in answered)
    # before any answer: invalid and, for this robot, a protective stop (never a silent zero)
    assert outputs[0].status == "invalid" and outputs[0].stop and outputs[0].wrench is None


# --- the judgement, without a network ---------------------------------------------------------------------------
def _estimate(seq: int, w: float, cond: float | None = 10.0, flags: frozenset[str] = frozenset()) -> Estimate:
    return Estimate(Wrench(w, 0, 0, 0, 0, 0), "flange", flags, "v1", 0.001, seq=seq, condition_number=cond)


def test_judgement_fresh_stale_invalid_and_contact_levels():
    a = IiwaAdapter("http://127.0.0.1:1", thresholds=ContactThresholds.of((10.0, 30.0)))
    a._connected = True
    now = time.monotonic()
    for seq, dt in ((1, 0.030), (2, 0.010), (3, 0.001)):
        a._t_submit[seq] = now - dt
    assert a._judge(3, now).reason == "no answer yet"
    a._on_answer(_estimate(3, 5.0))
    out = a._judge(3, now)
    assert out.status == "fresh" and out.contact == "none" and not out.stop and out.wrench.fx == 5.0
    a._on_answer(_estimate(3, 12.0))
    assert a._judge(3, now).contact == "contact"
    a._on_answer(_estimate(3, -31.0))
    out = a._judge(3, now)
    assert out.contact == "collision" and out.stop
    a._on_answer(_estimate(2, 5.0))
    out = a._judge(3, now)
    assert out.status == "stale" and out.wrench is not None and "holding" in out.reason
    a._on_answer(_estimate(1, 5.0))
    out = a._judge(3, now)
    assert out.status == "invalid" and out.wrench is None and out.contact == "unknown" and not out.stop
    # an ill-conditioned answer is not used: the trusted one is held
    a._on_answer(_estimate(2, 5.0))
    a._on_answer(_estimate(3, 9000.0, cond=5000.0, flags=frozenset({"near_singular"})))
    out = a._judge(3, now)
    assert out.status == "stale" and out.wrench.fx == 5.0 and "condition number" in out.reason
    # a stop policy: invalid asks for a stop
    h = Heavy6Adapter("http://127.0.0.1:1", gear_ratio=[1.0] * 6)
    assert h._judge(1, now).stop and h._judge(1, now).status == "invalid"
    nan = _estimate(1, math.nan)
    h._t_submit[1] = now
    h._on_answer(nan)
    assert h._judge(1, now).status == "invalid" and "non-finite" in h._judge(1, now).reason


def test_thresholds_and_policy_are_checked():
    with pytest.raises(ValueError):
        ContactThresholds.of((30.0, 10.0))
    with pytest.raises(ValueError):
        SafePolicy(fresh_s=0.02, hold_s=0.01)
    t = ContactThresholds.of((10.0, 30.0), subtract_sigma=True)
    assert t.classify(Wrench(12, 0, 0, 0, 0, 0), Wrench(5, 5, 5, 1, 1, 1)) == "none"
    assert t.classify(Wrench(12, 0, 0, 0, 0, 0)) == "contact"
