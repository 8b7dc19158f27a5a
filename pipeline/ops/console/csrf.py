"""CSRF protection: a random token per session, carried by every form, checked on every POST.

The token lives in the signed session cookie (SameSite=strict as well); a form posts it back as
the hidden field ``csrf`` and the JSON API as the ``X-CSRF-Token`` header. A request without the
session's token is refused with 403 before anything is done.
"""

from __future__ import annotations

import secrets
from collections.abc import MutableMapping
from typing import Any

SESSION_KEY = "csrf"
FIELD = "csrf"
HEADER = "x-csrf-token"


def token(session: MutableMapping[str, Any]) -> str:
    """The session's token, made on first use."""
    value = session.get(SESSION_KEY)
    if not isinstance(value, str) or len(value) < 32:
        value = secrets.token_urlsafe(32)
        session[SESSION_KEY] = value
    return value


def valid(session: MutableMapping[str, Any], sent: str | None) -> bool:
    """Whether ``sent`` is the session's token (constant-time comparison)."""
    expected = session.get(SESSION_KEY)
    return (isinstance(expected, str) and isinstance(sent, str)
            and secrets.compare_digest(expected.encode(), sent.encode()))
