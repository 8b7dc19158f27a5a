"""The console in-process (Starlette's TestClient over httpx): sign-in, CSRF, approve, reject,
promote refused, the JSON API, the default bind, and ``pipeline ops operator add``."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from pipeline.ops.console.app import create_app
from pipeline.ops.console.settings import DEFAULT_HOST, ConsoleSettings
from pipeline.ops.ledger import Ledger
from pipeline.signing import OPERATORS_DIR
from tests.pipeline.ops import console_world as cw


@pytest.fixture(scope="module")
def world(tmp_path_factory, lime):
    return cw.build_world(tmp_path_factory.mktemp("console"), lime, trust=cw.small_trust())


@pytest.fixture
def ledger(world):
    ledger = Ledger(world.ledger_url)
    yield ledger
    ledger.close()


def settings_of(world, tmp_path, **kw) -> ConsoleSettings:
    return ConsoleSettings(
        mission=world.mission, ledger_url=world.ledger_url, bundle=world.bundle,
        uplink_dir=tmp_path / "uplink", operator_keys=world.keys / OPERATORS_DIR,
        session_secret="test secret " * 4, update_key=world.keys,
        validate_dir=world.validate_dir, **kw)


@pytest.fixture(scope="module")
def sources(world):
    """The bundle and report, loaded once: explanations are cached across the tests."""
    from pipeline.ops.console.views import Sources

    return Sources.load(world.bundle, world.mission, world.validate_dir, 3600.0)


@pytest.fixture
def client(world, ledger, sources, tmp_path):
    app = create_app(settings_of(world, tmp_path), ledger=ledger, sources=sources)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        yield c


def csrf_of(html: str) -> str:
    return re.search(r'name="csrf" value="([^"]+)"', html).group(1)


def sign_in(client, password=cw.PASSWORD):
    token = csrf_of(client.get("/login").text)
    return client.post("/login", data={"operator": cw.OPERATOR, "password": password,
                                       "csrf": token})


def test_wrong_password_is_refused_and_pages_stay_closed(client):
    r = sign_in(client, password="not the password")
    assert r.status_code == 200 and "wrong operator name or password" in r.text
    r = client.get("/pending", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "/login"
    token = csrf_of(client.get("/login").text)
    r = client.post("/login", data={"operator": "mallory", "password": cw.PASSWORD,
                                    "csrf": token})
    assert "wrong operator name or password" in r.text


def test_sign_in_shows_pending_with_explanations(client):
    r = sign_in(client)
    assert r.status_code == 200 and r.url.path == "/pending"
    assert 'id="operator">ana<' in r.text
    assert "left to decide" in r.text and "Operator instructions" in r.text
    assert "wheel rw_x saturation %" in r.text and "Nearest validation sanity case" in r.text
    assert "The observation the agent saw" in r.text and "<code>battery_charge_fraction" in r.text


def test_forms_without_the_session_token_are_refused(client, ledger):
    sign_in(client)
    pid = ledger.pending(limit=1)[0]["id"]
    before = ledger.counts()
    for data in ({"id": str(pid)}, {"id": str(pid), "csrf": "forged" * 8}):
        r = client.post("/pending/approve", data=data)
        assert r.status_code == 403 and "CSRF" in r.text
    r = client.post(f"/pending/{pid}/reject", data={"reason": "x"})
    assert r.status_code == 403
    assert ledger.counts() == before  # nothing recorded, nothing signed


def test_approve_signs_a_file_and_records_who(client, ledger, tmp_path):
    page = sign_in(client).text
    pending = ledger.pending(limit=5)
    d = pending[0]
    r = client.post("/pending/approve", data={"id": str(d["id"]), "csrf": csrf_of(page)})
    assert r.status_code == 200 and "approval file ready to uplink" in r.text, r.text
    review = ledger.decision(d["id"])["review"]
    assert review["verdict"] == "approved" and review["operator"] == "ana"
    files = [p for p in (tmp_path / "uplink").iterdir()]
    assert len(files) == 1 and files[0].name.startswith("approval-ana-")
    assert review["approval_file"] == str(files[0])
    assert not any(p.name.startswith(".partial") for p in (tmp_path / "uplink").iterdir())
    # the same decision again: refused, shown in the page, no second file
    r = client.post("/pending/approve", data={"id": str(d["id"]), "csrf": csrf_of(r.text)})
    assert "not done" in r.text and "already approved" in r.text
    assert len(list((tmp_path / "uplink").iterdir())) == 1


def test_the_approval_file_verifies_against_the_bundle(client, ledger, tmp_path, world):
    import json

    from flight_bundle.updates.signature import PublicKey, bundle_id, verify_manifest
    from schemas.update import MANIFEST_NAME, ApprovalFile, UpdateManifest

    page = sign_in(client).text
    d = ledger.pending(limit=1)[0]
    client.post("/pending/approve", data={"id": str(d["id"]), "csrf": csrf_of(page)})
    (upd,) = list((tmp_path / "uplink").iterdir())
    manifest = UpdateManifest.model_validate_json((upd / MANIFEST_NAME).read_text())
    assert manifest.kind == "approval" and manifest.bundle_id == bundle_id(world.bundle)
    key = PublicKey.from_json((world.keys / OPERATORS_DIR / "ana.json").read_text(), "ana")
    verify_manifest(manifest, key, str(upd))  # raises if not signed by ana's key
    (a,) = ApprovalFile.model_validate(json.loads((upd / "approvals.json").read_text())).approvals
    assert (a.cycle, a.action, a.operator) == (d["cycle"], d["action"], "ana")
    assert a.time_s == pytest.approx(d["time_s"]) and a.expires_s == pytest.approx(
        d["time_s"] + 3600.0)


def test_reject_needs_a_reason_and_records_it(client, ledger):
    page = sign_in(client).text
    d = ledger.pending(limit=1)[0]
    r = client.post(f"/pending/{d['id']}/reject", data={"reason": "  ", "csrf": csrf_of(page)})
    assert "a rejection needs a reason" in r.text
    r = client.post(f"/pending/{d['id']}/reject",
                    data={"reason": "eclipse in 4 min", "csrf": csrf_of(r.text)})
    assert "rejected by ana: eclipse in 4 min" in r.text
    review = ledger.decision(d["id"])["review"]
    assert review["verdict"] == "rejected" and review["reason"] == "eclipse in 4 min"


def test_promote_an_unearned_action_says_what_is_missing(client, ledger, tmp_path):
    page = sign_in(client).text
    r = client.get("/actions")
    assert "has not earned autonomy" in r.text and "min_reviewed" in r.text
    r = client.post("/actions/drift/promote", data={"csrf": csrf_of(page)})
    assert "promote drift to autonomous: not done" in r.text
    assert "criteria not met" in r.text and "min_reviewed" in r.text
    assert ledger.promotions("drift") == []
    assert not (tmp_path / "uplink").exists() or not any((tmp_path / "uplink").iterdir())


def test_bundle_page_shows_gate_plots_and_timeline(client):
    sign_in(client)
    r = client.get("/bundle")
    assert 'id="gate">PASSED<' in r.text
    assert "saturation_vs_battery_attribution.png" in r.text
    assert r.text.count("<tr class=\"decision\">") >= 10
    png = client.get("/plots/saturation_vs_battery_blend.png")
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    assert client.get("/plots/..%2Freport.json").status_code == 404


def test_json_api_needs_a_session_and_the_token_header(client, ledger):
    assert client.get("/api/pending").status_code == 401
    r = client.post("/api/session", json={"operator": "ana", "password": "nope nope nope"})
    assert r.status_code == 401
    r = client.post("/api/session", json={"operator": "ana", "password": cw.PASSWORD})
    token = r.json()["csrf"]
    items = client.get("/api/pending").json()["items"]
    assert items and items[0]["explanation"]["available"]
    d = items[0]
    assert client.post("/api/approve", json={"ids": [d["id"]]}).status_code == 403
    r = client.post("/api/approve", json={"ids": [d["id"]]}, headers={"X-CSRF-Token": token})
    assert r.status_code == 200 and r.json()["ok"], r.json()
    assert ledger.decision(d["id"])["review"]["operator"] == "ana"


def test_the_console_binds_to_localhost_unless_told(world, tmp_path, monkeypatch):
    import uvicorn
    from typer.testing import CliRunner

    from pipeline.cli.app import app

    assert DEFAULT_HOST == "127.0.0.1"
    assert settings_of(world, tmp_path).host == "127.0.0.1"
    seen = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: seen.update(kw))
    args = ["ops", "serve", "missions/lime.yaml", "--bundle", str(world.bundle), "--ops",
            str(world.ops_dir), "--keys", str(world.keys)]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert seen["host"] == "127.0.0.1"
    res = CliRunner().invoke(app, [*args, "--host", "0.0.0.0"])
    assert res.exit_code == 0 and seen["host"] == "0.0.0.0"


def test_operator_add_stores_an_argon2_hash(world, ledger):
    from typer.testing import CliRunner

    from pipeline.cli.app import app

    base = ["ops", "operator", "add", "missions/lime.yaml", "--ops", str(world.ops_dir)]
    res = CliRunner().invoke(app, [*base, "bo", "--password-stdin"], input="short\n")
    assert res.exit_code == 2 and "at least 10 characters" in res.output
    res = CliRunner().invoke(app, [*base, "Bad Name", "--password-stdin"], input="x" * 12 + "\n")
    assert res.exit_code == 2 and "lower-case" in res.output
    res = CliRunner().invoke(app, [*base, "bo", "--password-stdin"], input="long enough pw\n")
    assert res.exit_code == 0, res.output
    stored = ledger.operator_hash("bo")
    assert stored.startswith("$argon2id$") and "long enough pw" not in stored
    res = CliRunner().invoke(app, [*base, "bo", "--password-stdin"], input="long enough pw\n")
    assert res.exit_code == 2 and "exists" in res.output


def test_pending_filters_by_action_and_marks_superseded(client, ledger):
    sign_in(client)
    r = client.get("/pending?action=charge")
    assert r.status_code == 200
    ids = re.findall(r'id="decision-(\d+)"', r.text)
    assert ids and all(ledger.decision(int(i))["action"] == "charge" for i in ids)
    assert "superseded: cycle" in r.text  # the newest decisions desaturate: charge is stale
    assert client.get("/pending?action=slew").status_code == 404


def test_status_cache_serves_the_last_figures_while_weighing_new_ones():
    import threading
    import time

    from pipeline.ops.console.views import StatusCache

    cache = StatusCache()
    assert cache.get("a", lambda: ["A"]) == (["A"], False)  # the first request waits
    release = threading.Event()

    def weigh_b():
        release.wait(5)
        return ["B"]

    assert cache.get("b", weigh_b, stale_wait_s=0.01) == (["A"], True)
    release.set()
    deadline = time.monotonic() + 5
    while cache.get("b", weigh_b, stale_wait_s=0.01) != (["B"], False):
        assert time.monotonic() < deadline, "the new figures never arrived"
        time.sleep(0.01)

    def broken():
        raise RuntimeError("database is locked")

    cache.get("c", broken, stale_wait_s=1.0)
    assert cache.get("c", broken, stale_wait_s=1.0)[0] == ["B"]
    assert "database is locked" in cache.error


def test_a_pass_worth_of_approvals_goes_in_one_signed_file(client, ledger, tmp_path):
    import json

    page = sign_in(client).text
    assert 'form="approve-many"' in page
    ids = [d["id"] for d in ledger.pending(limit=3)]
    r = client.post("/pending/approve", data={"id": [str(i) for i in ids], "csrf": csrf_of(page)})
    assert "signed 3 approval(s)" in r.text, r.text[-2000:]
    (upd,) = list((tmp_path / "uplink").iterdir())
    assert len(json.loads((upd / "approvals.json").read_text())["approvals"]) == 3
    assert all(ledger.decision(i)["review"]["approval_file"] == str(upd) for i in ids)


def test_repeated_wrong_passwords_make_the_name_wait(client):
    from pipeline.ops.console.auth import SignInThrottle

    for _ in range(5):
        assert "wrong operator name or password" in sign_in(client, password="guess guess").text
    r = sign_in(client)  # the right password, too late
    assert "too many wrong passwords for" in r.text and "try again in 15 min" in r.text
    assert client.get("/pending", follow_redirects=False).status_code == 303
    t = SignInThrottle(max_failures=2, window_s=60.0)
    t.failed("bo", now=0.0)
    t.failed("bo", now=10.0)
    assert t.wait_s("bo", now=20.0) == pytest.approx(40.0)
    assert t.wait_s("bo", now=61.0) == 0.0  # the first failure left the window
