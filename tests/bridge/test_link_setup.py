"""The supervisor's link set-up as pure logic (rdv_mav/bridge/supervisor/setup.py, D79): the stream
rates in two ACK rounds; a refused optional stream is reported and flown without, a refused
control-rate stream keeps the vehicle in CONFIGURE (end to end: tests/bridge/test_bridge_links.py)."""

from __future__ import annotations

from rdv_mav.bridge.links import CommandAcks
from rdv_mav.bridge.supervisor.actions import Do
from rdv_mav.bridge.supervisor.setup import LinkSetup, interval_requests

SYS, COMP = 1, 191


def _setup(**kw):
    optional, essential = interval_requests(lockstep=False, rate_hz=250.0, hover_estimate=True, phases=True)
    acks = CommandAcks(SYS, COMP)
    return LinkSetup(acks, optional, essential, 1.0, {"interval_refusals": 0}), acks


def _send(acks, actions):
    """The daemon's ``_command`` for the round's requests: each counted in the round the plan began."""
    sent = []
    for a in actions:
        if a.kind is Do.COMMAND:
            assert a.more
            acks.sent(a.command.command)
            sent.append(int(a.command.params[0]))
    return sent


def test_the_requests_are_what_each_mode_needs():
    opt, ess = interval_requests(lockstep=True, rate_hz=250.0, hover_estimate=False, phases=False)
    assert ess == [(31, 4000), (32, 4000)] and (2, -1) in opt and (105, -1) in opt
    opt, ess = interval_requests(lockstep=False, rate_hz=50.0, hover_estimate=True, phases=True)
    assert ess == [(31, 20000), (32, 20000)] and opt == [(105, 20000), (1, 500000), (245, 500000), (193, 500000)]


def test_a_refused_optional_stream_is_reported_once_and_the_control_rate_round_follows():
    s, acks = _setup()
    sent = _send(acks, s.step(0.0, 0.0, True, False))
    assert sent == [105, 1, 245, 193]
    for k, _ in enumerate(sent):
        acks.offer(511, 3 if k == 3 else 0, SYS, COMP)  # EKF_STATUS_REPORT denied
    out = s.step(0.1, 0.0, True, False)
    assert [a.kind for a in out if a.kind is Do.EVENT] and "refused 1 of 4 optional" in out[0].text
    assert _send(acks, out) == [31, 32] and s.counters["interval_refusals"] == 1
    acks.offer(511, 0, SYS, COMP)
    acks.offer(511, 0, SYS, COMP)
    assert [a.kind for a in s.step(0.2, 0.0, True, False)] == [Do.CONFIGURED]


def test_a_refused_control_rate_stream_never_configures_and_is_asked_again():
    s, acks = _setup()
    for _ in _send(acks, s.step(0.0, 0.0, True, False)):  # the optional round, all accepted
        acks.offer(511, 0, SYS, COMP)
    _send(acks, s.step(0.1, 0.0, True, False))
    acks.offer(511, 0, SYS, COMP)
    acks.offer(511, 4, SYS, COMP)  # LOCAL_POSITION_NED refused (FAILED)
    events = []
    for t in (0.2, 0.3, 1.2, 1.3, 2.2):
        out = s.step(t, 0.0, True, False)
        events += [a.text for a in out if a.kind is Do.EVENT]
        assert Do.CONFIGURED not in [a.kind for a in out]
        if _send(acks, out):
            acks.offer(511, 0, SYS, COMP)
            acks.offer(511, 4, SYS, COMP)
    assert len(events) == 1 and "not arming, asking again every 1 s" in events[0]  # said once
    assert s.counters["interval_refusals"] >= 2


def test_parameters_and_the_origin_hold_the_set_up():
    s, acks = _setup()
    out = s.step(0.0, 0.0, False, True)
    assert out[0].kind is Do.PARAMS and out[1].kind is Do.ORIGIN
    for _ in _send(acks, out):
        acks.offer(511, 0, SYS, COMP)
    for _ in _send(acks, s.step(0.1, 0.0, False, True)):
        acks.offer(511, 0, SYS, COMP)
    assert Do.CONFIGURED not in [a.kind for a in s.step(0.2, 0.0, False, False)]
    assert Do.CONFIGURED in [a.kind for a in s.step(0.2, 0.0, True, False)]
    s2, _ = _setup()
    assert Do.CONFIGURED not in [a.kind for a in s2.step(0.01, 0.0, True, False)]  # settles SETTLE_S first
