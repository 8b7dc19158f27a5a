"""Signed update manifests: what the ground signs verifies onboard, and nothing else."""

from __future__ import annotations

import pytest

from schemas.errors import UpdateError
from tests.flight_bundle.updates.kit import (
    make,
    policy_files,
)


def test_signed_update_verifies_and_a_changed_byte_does_not(kit):
    from flight_bundle.updates.signature import load_public_key, verify_manifest
    from schemas.update import UpdateManifest

    npz, meta = policy_files(kit["mission"], seed=1)
    m = make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
             kit["tmp"] / "u1", version=5)
    key = load_public_key(kit["bundle"])
    verify_manifest(m, key, "u1")
    forged = UpdateManifest.model_validate({**m.model_dump(mode="json"), "version": 6})
    with pytest.raises(UpdateError, match="does not verify"):
        verify_manifest(forged, key, "u1")


def test_update_make_refuses_a_key_the_bundle_does_not_trust(kit):
    from pipeline.signing import keygen

    other = kit["tmp"] / "other"
    keygen(other)
    npz, meta = policy_files(kit["mission"])
    with pytest.raises(UpdateError, match="is not the one bundle"):
        make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], other,
             kit["tmp"] / "u", version=1)
