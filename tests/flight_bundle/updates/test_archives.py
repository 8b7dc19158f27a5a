"""Hostile policy archives: every class is refused by name before it costs memory, onboard (the
watcher) and by the reader the ground shares; a refusal never blocks a later update."""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flight_bundle.inference import check_shapes
from flight_bundle.npz import read_arrays
from schemas.bundle import LayerMeta, PolicyMeta
from schemas.errors import BundleError
from tests.flight_bundle.updates.kit import (
    REASONS,
    bomb,
    drop,
    events,
    hostile_npz,
    make,
    make_watcher,
    npz_bytes,
    policy_files,
    record,
)

N_OBS, N_ACT = 5, 3
META = PolicyMeta(
    layers=(LayerMeta(weight="w0", bias="b0", activation="tanh"),
            LayerMeta(weight="w1", bias="b1", activation="identity")),
    observation_names=tuple(f"o{i}" for i in range(N_OBS)),
    action_names=tuple(f"a{i}" for i in range(N_ACT)),
)
LIMIT = 512 * 1024
HYP = settings(max_examples=40, deadline=None,
               suppress_health_check=[HealthCheck.function_scoped_fixture])


def _read(data: bytes, max_bytes: int = LIMIT, max_entries: int = 16):
    return read_arrays(data, "policy.npz", max_entries=max_entries, max_bytes=max_bytes,
                       expect=lambda shapes: check_shapes(META, shapes))


def _good(hidden=8, seed=0, dtype=np.float64) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"w0": rng.normal(size=(hidden, N_OBS)).astype(dtype),
            "b0": rng.normal(size=hidden).astype(dtype),
            "w1": rng.normal(size=(N_ACT, hidden)).astype(dtype),
            "b1": np.zeros(N_ACT, dtype)}


# -- the reader alone: each class of hostile archive -------------------------------------------

@HYP
@given(st.integers(1, 32), st.integers(0, 2**16), st.sampled_from([np.float16, np.float32,
                                                                  np.float64]),
       st.booleans())
def test_good_archives_read_exactly_as_numpy_does(hidden, seed, dtype, compressed):
    arrays = _good(hidden, seed, dtype)
    got = _read(npz_bytes(arrays, compressed))
    assert sorted(got) == sorted(arrays)
    for k, v in arrays.items():
        np.testing.assert_array_equal(got[k], v)
        assert got[k].dtype == v.dtype


@HYP
@given(st.binary(max_size=4096))
def test_random_bytes_are_refused_as_not_a_zip_or_damaged(data):
    with pytest.raises(BundleError, match="policy.npz: "):
        _read(data)


@HYP
@given(st.binary(max_size=64))
def test_random_bytes_behind_a_zip_signature_are_refused(tail):
    with pytest.raises(BundleError, match="damaged zip|entr"):
        _read(b"PK\x03\x04" + tail)


@HYP
@given(st.data())
def test_truncated_archives_are_refused_at_every_length(data):
    full = npz_bytes(_good(), compressed=data.draw(st.booleans()))
    cut = data.draw(st.integers(0, len(full) - 1))
    with pytest.raises(BundleError):
        _read(full[:cut])


@HYP
@given(st.data())
def test_flipped_bytes_never_escape_as_another_exception(data):
    full = bytearray(npz_bytes(_good()))
    for _ in range(data.draw(st.integers(1, 4))):
        full[data.draw(st.integers(0, len(full) - 1))] ^= data.draw(st.integers(1, 255))
    try:
        got = _read(bytes(full))
    except BundleError:
        return
    assert sorted(got) == ["b0", "b1", "w0", "w1"]  # a flip in slack bytes may be harmless


@settings(max_examples=6, deadline=None)
@given(st.integers(LIMIT + 8, 8 * LIMIT))
def test_zip_bombs_of_any_size_past_the_limit_are_refused_by_their_headers(n_bytes):
    data = bomb(n_bytes)
    assert len(data) < n_bytes // 50  # it is a bomb: tiny compressed
    with pytest.raises(BundleError, match=r"entry 'w0.npy': decompresses past"):
        _read(data)


@pytest.mark.slow
def test_a_300_mb_bomb_is_refused_without_decompressing_it():
    import resource

    data = bomb(300 * 1024 * 1024)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(BundleError, match="decompresses past"):
        _read(data, max_bytes=16 * 1024 * 1024)
    grew_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
    assert grew_kib < 32 * 1024


def _lying_size(arrays: dict[str, np.ndarray], victim: str, factor: int) -> bytes:
    """An archive whose ``victim`` entry declares ``factor`` times fewer bytes than it holds."""
    data = bytearray(npz_bytes(arrays, compressed=False))
    with zipfile.ZipFile(io.BytesIO(bytes(data))) as z:
        info = z.getinfo(f"{victim}.npy")
    real = info.file_size.to_bytes(4, "little")
    fake = (info.file_size // factor).to_bytes(4, "little")
    return bytes(data).replace(real * 2, fake * 2)  # compressed == uncompressed when stored


@pytest.mark.parametrize("factor", [2, 7])
def test_an_entry_whose_zip_size_lies_is_refused_by_name(factor):
    data = _lying_size(_good(hidden=64), "w0", factor)
    with pytest.raises(BundleError, match="entry 'w0.npy'"):
        _read(data)


@HYP
@given(st.sampled_from(["w0", "b0", "w1", "b1"]), st.integers(1, 4), st.integers(0, 2))
def test_shapes_that_do_not_chain_name_the_layer(victim, grow, extra_dims):
    arrays = _good()
    shape = list(arrays[victim].shape)
    shape[-1] += grow
    arrays[victim] = np.zeros(tuple(shape) + (1,) * extra_dims)
    with pytest.raises(BundleError, match=r"layers\[\d\]|dimensions"):
        _read(npz_bytes(arrays))


@HYP
@given(st.sampled_from(["<i4", "<i8", "<u2", "<c16", "|b1", "<U4", "|S8", "<M8[s]",
                        "<f4,<f4", ">c8", "<g"]))
def test_wrong_dtypes_are_refused_by_name(dtype):
    arrays = _good()
    try:
        arrays["w1"] = np.zeros(arrays["w1"].shape, dtype=np.dtype(dtype))
    except TypeError:
        pytest.skip("dtype not available on this platform")
    if np.dtype(dtype) == np.dtype(np.float64):
        pytest.skip("long double is float64 here")
    with pytest.raises(BundleError, match=r"entry 'w1.npy': (dtype|not a readable)"):
        _read(npz_bytes(arrays))


@pytest.mark.parametrize("case", ["not_zip", "empty_zip", "dir_entry", "traversal", "not_npy",
                                  "too_many", "unused", "missing", "object", "bad_header"])
def test_structural_classes_are_refused_with_the_entry_named(case):
    arrays = _good()
    buf = io.BytesIO()
    expect = {"not_zip": "not a zip archive", "empty_zip": "holds no arrays",
              "dir_entry": "plain 'NAME.npy'", "traversal": "plain 'NAME.npy'",
              "not_npy": "plain 'NAME.npy'", "too_many": "more than the 16 allowed",
              "unused": "not used by policy.json", "missing": "no array 'b1'",
              "object": "entry 'w0.npy'", "bad_header": "entry 'w0.npy': not a readable"}[case]
    with zipfile.ZipFile(buf, "w") as z:
        if case == "not_zip":
            pass
        elif case in ("dir_entry", "traversal", "not_npy"):
            name = {"dir_entry": "sub/w0.npy", "traversal": "../w0.npy",
                    "not_npy": "w0.pkl"}[case]
            z.writestr(name, b"x")
        elif case == "too_many":
            for i in range(17):
                z.writestr(f"x{i}.npy", b"x")
        elif case == "object":
            z.writestr("w0.npy", _npy_bytes(np.array([{"a": 1}], dtype=object)))
        elif case == "bad_header":
            z.writestr("w0.npy", b"\x93NUMPY\x01\x00\x10\x00{'descr': <f8"  + b" " * 8)
        elif case != "empty_zip":
            for k, v in arrays.items():
                if case == "missing" and k == "b1":
                    continue
                z.writestr(f"{k}.npy", _npy_bytes(v))
            if case == "unused":
                z.writestr("spare.npy", _npy_bytes(np.zeros(3)))
    data = b"GIF89a" + buf.getvalue() if case == "not_zip" else buf.getvalue()
    with pytest.raises(BundleError, match=expect):
        _read(data)


def _npy_bytes(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr, allow_pickle=True)
    return buf.getvalue()


@HYP
@given(st.sampled_from(["w0", "b0", "w1", "b1"]), st.sampled_from([np.nan, np.inf, -np.inf]))
def test_non_finite_weights_are_refused_by_the_policy(victim, value):
    from flight_bundle.inference import NumpyPolicy

    arrays = _good()
    arrays[victim].flat[0] = value
    with pytest.raises(BundleError, match=f"array '{victim}' holds non-finite"):
        NumpyPolicy(META, _read(npz_bytes(arrays)))


# -- onboard: a signed hostile archive is refused, moved, and blocks nothing ------------------

@pytest.mark.parametrize("kind", sorted(REASONS))
def test_signed_hostile_archive_is_refused_moved_and_the_next_update_is_taken(kit, kind):
    runtime, watcher = make_watcher(kit)
    runtime.cycle(record(0.0))
    _, meta = policy_files(kit["mission"])
    make("policy", {"policy.npz": hostile_npz(kind, kit["mission"]), "policy.json": meta},
         kit["bundle"], kit["keys"], kit["tmp"] / "bad", version=2, check=False)
    drop(kit["tmp"] / "bad", kit["exchange"])
    watcher.between_cycles()
    outbox = kit["tmp"] / "outbox"
    rej = events(outbox, "update_rejected")
    assert len(rej) == 1 and REASONS[kind] in rej[0]["detail"]["reason"], rej
    assert rej[0]["detail"]["moved_to"].startswith("rejected/")
    assert not (kit["exchange"] / "bad").exists() and not events(outbox, "update_error")
    # a restart, then a good update: taken at once
    runtime, watcher = make_watcher(kit)
    npz, meta = policy_files(kit["mission"], seed=3)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "good", version=3)
    drop(kit["tmp"] / "good", kit["exchange"])
    watcher.between_cycles()
    assert [e["detail"]["version"] for e in events(outbox, "update_accepted")] == [3]
    assert len(events(outbox, "update_rejected")) == 1  # the bad one told once, not replayed


def test_validation_crashing_with_any_exception_refuses_the_update_and_goes_on(kit, monkeypatch):
    import flight_bundle.updates.watcher as watcher_module

    runtime, watcher = make_watcher(kit)
    npz, meta = policy_files(kit["mission"], seed=4)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p4", version=4)
    drop(kit["tmp"] / "p4", kit["exchange"])

    def boom(*a, **k):
        raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr(watcher_module, "build_changes", boom)
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    assert len(rej) == 1 and "RecursionError" in rej[0]["detail"]["reason"]
    assert "p4" in rej[0]["detail"]["reason"] and not (kit["exchange"] / "p4").exists()
