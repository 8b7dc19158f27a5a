"""The console in a real browser: Debian's Chromium driven by Playwright, the app served by
uvicorn in a thread. Sign in, approve a pending recommendation by clicking, see the ledger
change, try to promote an action that has not earned it and read why not.

Outside CI the test skips (with the reason) when Playwright or the browser cannot start; under
``CI=true`` it fails instead.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

import pytest

from tests.pipeline.ops import console_world as cw

CHROMIUM = Path("/usr/bin/chromium")
IN_CI = os.environ.get("CI", "").lower() == "true"


def _unavailable(reason: str):
    if IN_CI:
        pytest.fail(f"CI=true: the browser test cannot run: {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import Error, sync_playwright
    except ImportError as exc:
        _unavailable(f"playwright is not installed ({exc})")
    if not CHROMIUM.exists():
        _unavailable(f"no browser at {CHROMIUM} (apt-get install chromium)")
    p = sync_playwright().start()
    try:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox"])
    except Error as exc:
        p.stop()
        _unavailable(f"chromium does not start: {str(exc).splitlines()[0]}")
    yield b
    b.close()
    p.stop()


@pytest.fixture(scope="module")
def served(tmp_path_factory, lime):
    import uvicorn

    from pipeline.ops.console.app import create_app
    from pipeline.ops.console.settings import ConsoleSettings
    from pipeline.signing import OPERATORS_DIR

    root = tmp_path_factory.mktemp("browser")
    world = cw.build_world(root, lime, trust=cw.small_trust())
    settings = ConsoleSettings(
        mission=world.mission, ledger_url=world.ledger_url, bundle=world.bundle,
        uplink_dir=root / "uplink", operator_keys=world.keys / OPERATORS_DIR,
        session_secret="browser test secret " * 3, update_key=world.keys,
        validate_dir=world.validate_dir)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port,
                                           log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            pytest.fail("uvicorn did not start the console within 20 s")
        time.sleep(0.05)
    yield world, f"http://127.0.0.1:{port}", root
    server.should_exit = True
    thread.join(timeout=10)


@pytest.mark.slow
def test_sign_in_approve_and_promote_in_a_browser(browser, served, tmp_path):
    from pipeline.ops.ledger import Ledger

    world, url, root = served
    ledger = Ledger(world.ledger_url)
    page = browser.new_page(viewport={"width": 1360, "height": 940})
    page.goto(f"{url}/pending")
    assert page.url.endswith("/login")
    page.fill("input[name=operator]", cw.OPERATOR)
    page.fill("input[name=password]", "wrong password!")
    page.click("#sign-in")
    assert "wrong operator name or password" in page.inner_text("#login-error")
    page.fill("input[name=operator]", cw.OPERATOR)
    page.fill("input[name=password]", cw.PASSWORD)
    page.click("#sign-in")
    page.wait_for_url(f"{url}/pending")
    assert page.inner_text("#operator") == cw.OPERATOR

    # a desaturate recommendation: approve it by clicking
    page.click("#only-desaturate")
    page.wait_for_url(f"{url}/pending?action=desaturate")
    target = ledger.pending(limit=1, action="desaturate")[0]
    card = page.locator(f"#decision-{target['id']}")
    assert "wheel" in card.inner_text() and "left to decide" in card.inner_text()
    shot = tmp_path / "console.png"
    card.scroll_into_view_if_needed()
    page.screenshot(path=str(shot))
    print(f"screenshot: {shot}")
    before = ledger.counts()["approvals"]
    page.click(f"#approve-{target['id']}")
    page.wait_for_selector("#flash")
    flash = page.inner_text("#flash")
    assert "done" in flash and "approval file ready to uplink" in flash, flash
    assert page.locator(f"#decision-{target['id']}").count() == 0  # no longer pending
    assert ledger.counts()["approvals"] == before + 1
    assert ledger.decision(target["id"])["review"]["operator"] == cw.OPERATOR
    page.click("text=Bundle in flight")
    assert f"cycle {target['cycle']}" in page.inner_text("#timeline")
    assert "approved" in page.inner_text("#timeline")

    # drift has not earned autonomy: the refusal says what is missing
    page.click("text=Actions")
    page.click("#promote-drift")
    page.wait_for_selector("#flash")
    why = page.inner_text("#flash-error")
    assert "criteria not met" in why and "min_reviewed" in why, why
    assert page.inner_text("#phase-drift") == "recommend"
    assert ledger.promotions("drift") == []
    # desaturate has (one approval, gate passed): promotion goes through and is recorded
    page.click("#promote-desaturate")
    page.wait_for_selector("#flash")
    assert "done" in page.inner_text("#flash"), page.inner_text("#flash")
    assert page.inner_text("#phase-desaturate") == "autonomous"
    (row,) = ledger.promotions("desaturate")
    assert row["operator"] == cw.OPERATOR and row["phase"] == "autonomous"
    page.close()
    ledger.close()
