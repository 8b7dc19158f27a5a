"""Runtime: one swap point between cycles, hooks that fail never stop it, no input crashes it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight_bundle import load_bundle
from flight_bundle.runtime import Runtime
from schemas.bundle import AuthoritySettings
from schemas.errors import BundleError, TelemetryError
from tests.flight_bundle.test_translator import good_record


class ListSink:
    def __init__(self):
        self.decisions, self.events = [], []

    def decision(self, record):
        json.dumps(record, allow_nan=False)  # every record is strict JSON
        self.decisions.append(record)

    def event(self, record):
        json.dumps(record, allow_nan=False)
        self.events.append(record)

    def close(self):
        pass


@pytest.fixture
def runtime(built):
    return Runtime(load_bundle(built.directory), ListSink(), clock=lambda: 42.0)


def test_swap_changes_authority_between_cycles(runtime):
    first = runtime.cycle(good_record())
    assert first.command is None and first.decision["approval"] == "pending"
    old = runtime.swap("operator pre-approved all", authority=AuthoritySettings(default="autonomous"),
                       version="v2")
    second = runtime.cycle(good_record())
    assert second.command is not None and second.decision["approval"] == "autonomous"
    swap = [e for e in runtime.sink.events if e["kind"] == "swap"][0]
    assert swap["detail"]["changed"] == ["authority", "version"] and swap["detail"]["to"] == "v2"
    runtime.swap("rollback", **{"authority": old.authority, "version": old.version})
    assert runtime.cycle(good_record()).command is None


def test_swap_refuses_a_policy_that_does_not_fit(runtime, lime):
    from schemas.specs import ObservationSpec

    spec = ObservationSpec(components=lime.observation_spec.components[:-1])
    before = runtime.parts
    with pytest.raises(BundleError, match="nothing was swapped"):
        runtime.swap("bad update", observation_spec=spec)
    assert runtime.parts is before


def test_a_failing_hook_is_reported_and_the_loop_goes_on(runtime):
    def broken(_rt):
        raise RuntimeError("disk full")

    runtime.hooks.append(broken)
    runtime.between_cycles()
    runtime.cycle(good_record())
    err = [e for e in runtime.sink.events if e["kind"] == "hook_error"][0]
    assert err["detail"] == {"hook": "broken", "error": "RuntimeError: disk full"}
    assert runtime.stats.hook_errors == 1


def test_refused_record_keeps_what_was_received(runtime):
    rec = good_record()
    rec["EPS_BATT_V"] = float("inf")
    out = runtime.cycle(rec)
    assert out.decision["action"] is None and out.decision["time_s"] == 600.0
    assert "EPS_BATT_V" not in out.decision["telemetry"]  # non-finite is not kept
    assert out.decision["telemetry"]["RW1_SPEED"] == 3000.0


values = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(), st.text(max_size=5),
    st.none(), st.lists(st.integers(), max_size=2), st.dictionaries(st.text(max_size=3),
                                                                    st.text(max_size=3)),
)


@settings(max_examples=100, deadline=None)
@given(changes=st.dictionaries(st.sampled_from(sorted(good_record()) + ["units", "X"]), values,
                               max_size=6),
       drop=st.lists(st.sampled_from(sorted(good_record())), max_size=3))
def test_no_record_crashes_a_cycle(built, changes, drop):
    rt = Runtime(load_bundle(built.directory), ListSink(), clock=lambda: 0.0)
    rec = good_record()
    for key in drop:
        rec.pop(key, None)
    rec.update(changes)
    out = rt.cycle(rec)
    d = out.decision
    if d["action"] is None:
        assert d["problems"] and d["approval"] == "none"
    else:
        assert np.isclose(sum(d["probs"].values()), 1.0) and not d["problems"]


def test_translator_errors_are_telemetry_errors(runtime):
    with pytest.raises(TelemetryError):
        runtime.parts.translator.translate({"units": "rpm"})


def test_a_defect_or_a_failing_sink_does_not_stop_the_loop(built):
    class BrokenSink(ListSink):
        def decision(self, record):
            raise OSError("No space left on device")

    lines = []
    rt = Runtime(load_bundle(built.directory), BrokenSink(), clock=lambda: 0.0)
    rt.log = lines.append

    def explode(_record):
        raise ZeroDivisionError("bug")

    rt.cycle(good_record())
    rt.parts.translator.translate = explode  # a defect inside the translator
    out = rt.cycle(good_record())
    assert out.decision["problems"] == ["internal error while translating: ZeroDivisionError: bug"]
    assert rt.stats.sink_errors == 2 and rt.stats.internal_errors == 1
    assert lines[0] == "sink error: OSError: No space left on device"
