"""The fault spec grammar and the byte-level injector."""

from __future__ import annotations

import pytest

from host.loopback.faults import (
    FaultInjector,
    LightFault,
    TimedFault,
    parse_duration,
    parse_faults,
)


def test_full_spec_parses():
    plan = parse_faults(
        "corrupt=0.001, drop=0.002,split=0.2/10ms,noise=3,silent=2@5s+3s,silent=1,"
        "reboot=3@20s,hide=1@1.5+500ms,vanish=30s+2s,vanish=40"
    )
    assert plan.corrupt == 0.001 and plan.drop == 0.002
    assert plan.split == 0.2 and plan.split_delay == pytest.approx(0.010)
    assert plan.noise == 3.0
    assert plan.timed == [
        TimedFault("silent", 2, 5.0, 3.0),
        TimedFault("silent", 1, 0.0, None),
        TimedFault("reboot", 3, 20.0, None),
        TimedFault("hide", 1, 1.5, 0.5),
        TimedFault("vanish", 0, 30.0, 2.0),
        TimedFault("vanish", 0, 40.0, 1.0),
    ]
    assert plan.addresses == {1, 2, 3}


def test_light_faults_parse_with_defaults():
    plan = parse_faults("flicker=1000, flicker=500/120@2s+1s, pwm=300, pwm=40/0.5/250@1s")
    assert plan.light == [
        LightFault("flicker", 1000.0, 100.0, 0.0, 0.0, None),
        LightFault("flicker", 500.0, 120.0, 0.0, 2.0, 1.0),
        LightFault("pwm", 300.0, 1000.0, 0.2, 0.0, None),
        LightFault("pwm", 40.0, 250.0, 0.5, 1.0, None),
    ]
    assert plan.timed == [] and plan.addresses == set()
    assert plan.light[3].board_kw() == {"pwm": 40.0, "pwm_duty": 0.5, "pwm_hz": 250.0}
    assert plan.light[0].board_kw(on=False) == {"flicker": 0.0, "flicker_hz": 100.0}


def test_empty_spec_is_no_faults():
    for spec in ("", None, " , "):
        plan = parse_faults(spec)
        assert plan.corrupt == plan.drop == plan.split == plan.noise == 0 and plan.timed == []


@pytest.mark.parametrize(
    ("spec", "words"),
    [
        ("corrupt=2", "0..1"),
        ("corrupt=x", "probability"),
        ("drop", "KIND=VALUE"),
        ("bogus=1", "unknown fault 'bogus'"),
        ("silent=0", "1..254"),
        ("silent=a", "node address"),
        ("reboot=2", "needs a time"),
        ("reboot=2@1s+2s", "no duration"),
        ("silent=2@soon", "bad time"),
        ("split=0.1/forever", "bad delay"),
        ("noise=-1", ">= 0"),
        ("vanish=x", "bad time"),
        ("flicker=loud", "expected a number for counts"),
        ("flicker=5000", "within 0..4095"),
        ("flicker=100/1/2", "flicker=COUNTS[/HZ]"),
        ("pwm=100/1.5", "duty 1.5 must be within 0..1"),
        ("pwm=100/0.2/0", "frequency (Hz) 0 must be within"),
        ("pwm=100/0.2/1000/3", "pwm=COUNTS[/DUTY[/HZ]]"),
        ("pwm=100@later", "bad time"),
        ("flicker=100+-1s", "bad duration"),
    ],
)
def test_bad_specs_say_what_is_wrong(spec, words):
    with pytest.raises(ValueError) as err:
        parse_faults(spec)
    msg = str(err.value)
    assert words in msg and "\n" not in msg


def test_durations():
    assert parse_duration("2") == 2.0
    assert parse_duration("500ms") == pytest.approx(0.5)
    assert parse_duration("300us") == pytest.approx(3e-4)
    assert parse_duration("1min") == 60.0
    with pytest.raises(ValueError):
        parse_duration("1h")


def test_injector_rates_and_counts_are_seeded():
    data = bytes(range(256)) * 40
    a = FaultInjector(parse_faults("corrupt=0.05,drop=0.05"), seed=3)
    b = FaultInjector(parse_faults("corrupt=0.05,drop=0.05"), seed=3)
    out = a.garble(data)
    assert out == b.garble(data)
    dropped, corrupted = a.counts["drop"], a.counts["corrupt"]
    assert len(out) == len(data) - dropped
    assert 0.03 * len(data) < dropped < 0.07 * len(data)
    assert 0.03 * len(data) < corrupted < 0.07 * len(data)


def test_injector_without_faults_is_identity():
    inj = FaultInjector(parse_faults(""), seed=1)
    data = b"\x01\x02\x00"
    assert inj.garble(data) is data
    assert inj.split_point(data) is None and inj.next_noise_gap() is None
    assert inj.counts == {}


def test_split_points_are_inside_the_frame():
    inj = FaultInjector(parse_faults("split=1"), seed=2)
    for n in range(2, 40):
        k = inj.split_point(bytes(n))
        assert k is not None and 1 <= k < n
    assert inj.counts["split"] == 38
