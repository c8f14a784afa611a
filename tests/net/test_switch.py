"""Live predictor switching on one side: what is offered, and the warm start of a switch."""

import math

import numpy as np
import pytest

from delaycomp.config import ConfigError
from delaycomp.net.switch import (
    PredictorSwitch,
    console_choices,
    initial_choice,
    live_choices,
    parse_schedule,
    predictor_name,
)
from delaycomp.predict.base import make_predictor
from delaycomp.signals import FORWARD_VARIABLES, Packet
from delaycomp.sim.channel import parse_delay
from delaycomp.sim.episode import EpisodeConfig
from delaycomp.sim.sides import LinkEnd
from tests.predict.checkpoints import write_models

DT, DELAY = 0.1, 0.5


def config(**kw):
    return EpisodeConfig.make(delay=parse_delay("1.0"), case="predicted", **kw)


def test_learned_is_offered_only_with_a_model_folder():
    plain = live_choices(config(predictor="conv"))
    assert list(plain) == ["none", "conv"]
    assert plain["none"].registry == "delayed"  # the delayed case's zero-order hold
    with_models = live_choices(config(predictor="conv", predictor_options={"models": "M"}))
    assert with_models["learned"].registry == "pilstm"
    assert with_models["learned"].options == {"models": "M"}
    assert with_models["conv"].options == {}  # conv takes no model folder
    gru = live_choices(config(predictor="gru", predictor_options={"models": "M"}))
    assert gru["learned"].registry == "gru"
    running = live_choices(config(predictor="conv",
                                  predictor_options={"models": "M", "inference": "running"}))
    assert running["learned"].options == {"models": "M", "inference": "running"}
    assert running["conv"].options == {}  # nor the learned predictors' inference mode
    assert [c["enabled"] for c in console_choices(config(predictor="conv"))] == [True, True,
                                                                                False]


def test_start_up_choice_and_wire_codes():
    assert initial_choice(config(predictor="conv")) == "conv"
    assert initial_choice(config(predictor="pilstm", predictor_options={"models": "M"})) \
        == "learned"
    assert initial_choice(EpisodeConfig.make(delay=parse_delay("1.0"), case="delayed")) == "none"
    other = config(predictor="extrapolate")
    assert initial_choice(other) == "extrapolate" and "extrapolate" in live_choices(other)
    assert [predictor_name(c, other) for c in (0, 1, 2, 3)] == ["none", "conv", "learned",
                                                                "extrapolate"]
    assert predictor_name(4, other) is None and predictor_name(0.5, other) is None
    assert predictor_name(math.inf, other) is None


def test_schedule_parses_and_bad_text_is_one_clear_error():
    assert parse_schedule("40:conv, 20.5:none") == [(20.5, "none"), (40.0, "conv")]
    assert parse_schedule(None) == []
    for bad in ("20", "x:none", "-1:none", "5:"):
        with pytest.raises(ConfigError, match="--switch-predictor: expected T:NAME"):
            parse_schedule(bad)


def _packets(k):
    """The packet sent at tick k - DELAY/DT, arriving at tick k: a ramp and a sine."""
    sent = round(k * DT - DELAY, 9)
    if sent < 0:
        return []
    return [Packet(k, sent, k * DT, {"x_mv": 0.02 * sent, "x_mw": 0.1 * np.sin(sent)})]


def _run_switch(switch, link_end, ticks, at, name):
    """Estimates of each tick, switch requested at tick ``at``; the received values (0 before
    any); the tick the switch completed."""
    out, rx, done = [], [], None
    for k in range(ticks):
        if k == at:
            assert switch.request(name) and switch.target == name
        link_end.receive(k * DT, _packets(k))
        rx.append([0.0 if s is None else s.value for s in link_end.samples()])
        if switch.advance() is not None:
            done = k
        out.append(switch.estimate(k * DT))
    return np.array(out), np.array(rx), done


def _reference(name, start, ticks, **options):
    """``name``'s predictors stepped from tick ``start`` on the same samples."""
    end = LinkEnd(FORWARD_VARIABLES)
    preds = [make_predictor(name, v, **options) for v in FORWARD_VARIABLES]
    out = []
    for k in range(ticks):
        end.receive(k * DT, _packets(k))
        samples = end.samples()
        out.append([p.step(k * DT, s) for p, s in zip(preds, samples, strict=True)]
                   if k >= start else [math.nan, math.nan])
    return np.array(out)


@pytest.mark.parametrize("warm_start_s", [100.0, 2.0])
def test_switched_in_conv_starts_from_the_kept_samples(warm_start_s):
    cfg = config(predictor="delayed")
    end = LinkEnd(FORWARD_VARIABLES, {v: make_predictor("delayed", v) for v in FORWARD_VARIABLES})
    switch = PredictorSwitch(end, live_choices(cfg), "none", DT, warm_start_s)
    at, ticks = 60, 90
    got, rx, done = _run_switch(switch, end, ticks, at, "conv")
    assert done == at  # within the tick's budget
    assert switch.active == "conv" and switch.history_ticks == round(warm_start_s / DT)
    np.testing.assert_array_equal(got[:at], rx[:at])  # none: the delayed value itself
    # conv stepped over the kept ticks (all of them, or the last 2 s) before its first live
    # one is, bit for bit, a conv that ran from then on
    start = max(0, at - switch.history_ticks)
    np.testing.assert_array_equal(got[at:], _reference("conv", start, ticks)[at:])
    # and not a cold start (which returns the received value on its first step)
    assert abs(got[at, 0] - rx[at, 0]) > 1e-3


def test_switched_in_learned_is_warm_at_once(tmp_path):
    models = write_models(tmp_path, FORWARD_VARIABLES)  # window 10, horizon 0
    cfg = config(predictor="conv", predictor_options={"models": str(models)})
    end = LinkEnd(FORWARD_VARIABLES, {v: make_predictor("conv", v) for v in FORWARD_VARIABLES})
    switch = PredictorSwitch(end, live_choices(cfg), "conv", DT, warm_start_s=0.3,
                             budget_s=math.inf)
    assert switch.history_ticks == 10  # the window, not the shorter warm_start_s
    at, ticks = 30, 40
    got, _, done = _run_switch(switch, end, ticks, at, "learned")
    assert done == at
    assert all(p.warm for p in end.predictors)  # the network's own output, not conv's
    ref = _reference("pilstm", at - 10, ticks, models=str(models))
    np.testing.assert_allclose(got[at:], ref[at:], rtol=0, atol=1e-12)


def test_a_warm_up_over_the_budget_goes_on_over_ticks_and_catches_up():
    """With no time to spare, two kept ticks a tick: the old predictors run meanwhile, and
    the new ones, once active, are those that ran from the first kept tick."""
    cfg = config(predictor="delayed")
    end = LinkEnd(FORWARD_VARIABLES, {v: make_predictor("delayed", v) for v in FORWARD_VARIABLES})
    switch = PredictorSwitch(end, live_choices(cfg), "none", DT, warm_start_s=100.0,
                             budget_s=0.0)
    at, ticks = 20, 60
    got, rx, done = _run_switch(switch, end, ticks, at, "conv")
    # by tick k >= 20, 2 (k - 19) of the k kept ticks are replayed: all of them at k = 38
    assert done == 38
    np.testing.assert_array_equal(got[:done], rx[:done])  # still the hold until then
    np.testing.assert_array_equal(got[done:], _reference("conv", 0, ticks)[done:])


def test_asking_for_the_active_one_cancels_a_pending_switch():
    cfg = config(predictor="delayed")
    end = LinkEnd(FORWARD_VARIABLES, {v: make_predictor("delayed", v) for v in FORWARD_VARIABLES})
    switch = PredictorSwitch(end, live_choices(cfg), "none", DT, budget_s=0.0)
    for k in range(10):
        end.receive(k * DT, _packets(k))
        switch.estimate(k * DT)
    assert switch.request("conv") and switch.advance() is None and switch.pending == "conv"
    assert not switch.request("conv")  # already on its way
    assert switch.request("none") and switch.pending is None and switch.advance() is None
    assert switch.active == "none"


def test_a_predictor_not_offered_is_refused_and_nothing_changes():
    cfg = config(predictor="conv")
    end = LinkEnd(FORWARD_VARIABLES, {v: make_predictor("conv", v) for v in FORWARD_VARIABLES})
    switch = PredictorSwitch(end, live_choices(cfg), "conv", DT)
    before = end.predictors
    with pytest.raises(ValueError, match=r"'learned' is not offered here \(this side was "
                                         r"started without --models DIR\); offered: none, conv"):
        switch.request("learned")
    assert switch.active == "conv" and switch.pending is None and end.predictors is before
    assert not switch.request("conv") and switch.advance() is None  # already active
