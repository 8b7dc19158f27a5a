"""Operator passwords and sign-in: argon2id hashes in the ledger, the operator in the session.

Passwords are hashed with argon2-cffi's :class:`~argon2.PasswordHasher` (argon2id, its default
parameters); only the hash is stored (the ledger's ``operators`` table). A sign-in with an
unknown name costs the same hash verification as a wrong password, so the answer does not tell
which names exist; :class:`SignInThrottle` makes a name wait after repeated wrong passwords.
"""

from __future__ import annotations

import re
import time

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

from schemas.errors import ConfigError, Problem

#: Operator names: what approvals and the ledger record as "who".
NAME = re.compile(r"^[a-z][a-z0-9_.-]{0,63}$")
#: Shortest password accepted by ``pipeline ops operator add``.
MIN_PASSWORD = 10

_hasher = PasswordHasher()
# Verified against when the name is unknown (same cost as a real verification).
_DUMMY = _hasher.hash("not a password of anyone")


def check_name(name: str) -> str:
    """The operator name, or a ConfigError saying what a name may hold."""
    if not NAME.match(name):
        raise ConfigError([Problem("operator", "name", f"{name!r}: expected lower-case letters, "
                                   "digits, '_', '.', '-' (starting with a letter, <= 64)")])
    return name


def hash_password(password: str) -> str:
    """An argon2id hash of a new password.

    Raises:
        ConfigError: the password is shorter than :data:`MIN_PASSWORD`.
    """
    if len(password) < MIN_PASSWORD:
        raise ConfigError([Problem("operator", "password",
                                   f"expected at least {MIN_PASSWORD} characters, got "
                                   f"{len(password)}")])
    return _hasher.hash(password)


def verify_password(stored_hash: str | None, password: str) -> bool:
    """Whether ``password`` matches ``stored_hash`` (None: no such operator, always False)."""
    try:
        return _hasher.verify(stored_hash or _DUMMY, password) and stored_hash is not None
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


class SignInThrottle:
    """Refuses sign-ins for a name after ``max_failures`` wrong passwords within ``window_s``
    (in memory, per console process): guessing costs a wait, not only argon2's time.

    Args:
        max_failures: Wrong passwords allowed within the window.
        window_s: [s] How far back failures count.
    """

    def __init__(self, max_failures: int = 5, window_s: float = 900.0):
        self.max_failures = max_failures
        self.window_s = window_s
        self._failures: dict[str, list[float]] = {}

    def wait_s(self, name: str, now: float | None = None) -> float:
        """[s] How long ``name`` must wait before trying again (0: may try now)."""
        now = time.monotonic() if now is None else now
        recent = [t for t in self._failures.get(name, []) if now - t < self.window_s]
        self._failures[name] = recent
        if len(recent) < self.max_failures:
            return 0.0
        return self.window_s - (now - recent[-self.max_failures])

    def failed(self, name: str, now: float | None = None) -> None:
        self._failures.setdefault(name, []).append(time.monotonic() if now is None else now)

    def succeeded(self, name: str) -> None:
        self._failures.pop(name, None)
