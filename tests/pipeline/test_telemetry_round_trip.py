"""The twin's round trip on the 2U: twin state -> its columns with every conversion inverted
(raw int16 wheel counts, a scalar-first quaternion, GPS seconds, mV and signed mA, SOC in %,
raw temperature counts, a turned magnetometer) -> a CSV file -> the onboard translator = the
twin's own observation, within the columns' declared precisions; and the downlink's
re-derivation from that telemetry agrees with the translator."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import MISSIONS

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def twou():
    from schemas.loader import load_mission

    return load_mission(MISSIONS / "twou.yaml")


@pytest.fixture(scope="module")
def day(twou):
    """A seeded one-day twin rollout under random actions: (records, twin observations)."""
    from pipeline.telemetry_writer import telemetry_record
    from twin import make_env

    cfg = twou.translator_config
    env = make_env(twou, seed=5, duration_s=86400.0)
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(5)
    records, observations = [telemetry_record(env.unwrapped.state, twou, cfg)], [obs]
    while True:
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(3)))
        records.append(telemetry_record(env.unwrapped.state, twou, cfg))
        observations.append(obs)
        if terminated or truncated:
            break
    env.close()
    return records, np.array(observations, dtype=float)


def tolerances(twou) -> np.ndarray:
    """Per observation component, what the columns' precision allows: a wheel's raw count is
    0.5 rpm (half a count of rounding), the twin's observation is float32."""
    names = twou.observation_spec.names
    tol = np.full(len(names), 1e-6)
    for i, name in enumerate(names):
        if name.startswith("wheel_speed_fraction"):
            tol[i] = 0.25 / 6500.0 + 1e-6
    return tol


def test_the_2u_translates_back_to_the_twins_observation(tmp_path, twou, day):
    from flight_bundle.records import file_records
    from flight_bundle.translator import Translator
    from flight_bundle.unit_book import UnitBook
    from pipeline.telemetry_writer import write_telemetry

    records, observations = day
    assert len(records) == 289  # one day of 300 s decisions
    path = write_telemetry(tmp_path / "twou.csv", twou, records)
    header = path.read_text().splitlines()[0]
    assert "rw_x_count," in header and "eps_vbat_mv [mV]" in header  # raw counts have no unit
    translator = Translator(twou.translator_config, twou.observation_spec)
    book = UnitBook(twou.translator_config)
    got = np.array([translator.translate(book.apply(r)).observation for r in file_records(path)])
    err = np.abs(got - observations)
    assert (err <= tolerances(twou)).all(), dict(zip(twou.observation_spec.names, err.max(axis=0),
                                                     strict=True))
    # the raw columns really are raw: int16 counts written as unsigned, and the EPS's own figures
    wheels = np.array([[r[c] for c in ("rw_x_count", "rw_y_count", "rw_z_count")] for r in records])
    assert (wheels == np.round(wheels)).all() and (wheels > 32767).any()  # negative speeds
    assert {r["obc_temp"] for r in records} == {21.5}  # the declared simulated value
    # GPS seconds: the translator's time is seconds since the orbit epoch, monotonic
    times = [translator.translate(book.apply(r)).time_s for r in file_records(path)]
    assert np.all(np.diff(times) == pytest.approx(300.0, abs=1e-3))


def test_the_downlink_rederives_the_translators_observation(twou, day):
    from flight_bundle.downlink.derive import Deriver
    from flight_bundle.translator import Translator

    records, _ = day
    translator = Translator(twou.translator_config, twou.observation_spec)
    translations = [translator.translate(r) for r in records]
    columns = [c.column for c in twou.translator_config.columns]
    matrix = np.array([[t.telemetry[c] for c in columns] for t in translations])
    derived = Deriver(twou.translator_config, twou.observation_spec, columns).derive(matrix)
    np.testing.assert_allclose(derived, np.array([t.observation for t in translations]), atol=1e-12)


@pytest.mark.slow
def test_the_2u_trains_bundles_and_serves_a_day_of_its_own_telemetry(tmp_path, monkeypatch):
    """`pipeline run` on a tiny budget, `pipeline telemetry` for a day in the 2U's columns,
    `flight-bundle serve` of it: every cycle a recommendation; the housekeeping columns come
    down with their units."""
    from tests.pipeline.test_bundle_e2e import TINY, cli

    monkeypatch.setenv("CUBESAT_UPDATE_KEY_DIR", str(tmp_path / "keys"))
    run = tmp_path / "run"
    cli(str(BIN / "pipeline"), "run", "missions/twou.yaml", *TINY, "--out", str(run), "--force")
    archive = run / "bundle" / "twou-bundle.tar.zst"
    telemetry = tmp_path / "twou.csv"
    cli(str(BIN / "pipeline"), "telemetry", "missions/twou.yaml", "--out", str(telemetry),
        "--days", "1", "--bundle", str(archive))
    served = cli(str(BIN / "flight-bundle"), "serve", str(archive), "--telemetry", str(telemetry),
                 "--outbox", str(tmp_path / "out"))
    stats = json.loads(served.stdout.strip().splitlines()[-1])
    assert stats["cycles"] == len(telemetry.read_text().splitlines()) - 1
    assert stats["recommendations"] == stats["cycles"], stats
    table = tmp_path / "decoded.parquet"
    cli(str(BIN / "pipeline"), "downlink", "decode", str(tmp_path / "out"), "--out", str(table))
    schema = json.loads(table.with_suffix(".schema.json").read_text())
    names = {c["name"]: c for c in schema["columns"]}
    assert names["tlm.obc_temp [degC]"]["signal"] == "housekeeping"
    assert names["tlm.eps_tbat_raw [degC]"]["step"] == pytest.approx(0.05)  # "0.05 K"
    assert "tlm.mag_x_nt [nT]" in names
    subprocess.run([str(BIN / "pipeline"), "downlink", "plot", str(table), "--out",
                    str(tmp_path / "t.png")], cwd=ROOT, check=True, capture_output=True)
