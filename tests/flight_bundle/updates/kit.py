"""The kit of the drop-in update tests: seeded numpy policies, bundles, signed updates, drops.

Bundles here are built from small seeded numpy MLPs (no torch), with the update system's files
added through ``pipeline.signing.update_files_for_bundle`` as the bundle stage does.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from schemas.update import UpdateLimits

FAST = UpdateLimits(poll_interval_s=0.0, settle_s=0.2, incomplete_timeout_s=0.5,
                    health_cycles=3, dry_run_samples=64, hook_timeout_s=0.7, max_entries=8,
                    max_events_per_scan=4)


def policy_files(mission, seed=0, corrupt=False, hidden_act="tanh", blowup=None):
    """``policy.npz`` and ``policy.json`` bytes of a seeded 2-layer MLP for ``mission``.

    ``corrupt=True`` gives finite weights (so it passes its hash and the finiteness check)
    whose logits overflow to inf on every input: NaN probabilities.

    ``blowup=(k, threshold)`` makes a policy that is finite unless observation component ``k``
    exceeds ``threshold`` (normalised), where the logits overflow to inf (a health-check test).
    """
    from schemas.bundle import LayerMeta, PolicyMeta

    spec, names = mission.observation_spec, mission.action_spec.names
    rng = np.random.default_rng(seed)
    hidden = 8
    w0 = rng.normal(0, 0.5, (hidden, spec.size))
    b0 = rng.normal(0, 0.1, hidden)
    w1 = rng.normal(0, 1.0, (len(names), hidden))
    b1 = np.zeros(len(names))
    if corrupt:
        w0 *= 0.01
        b0[:] = 3.0  # every hidden unit near tanh(3) = 0.995
        w1[:] = 1.7e308  # finite, but 8 of them add up past the largest float
    if blowup is not None:
        k, threshold = blowup
        hidden_act = "relu"
        w0[:] = 0.0
        w0[:2, k] = 50.0
        b0[:] = 0.0
        b0[:2] = -50.0 * threshold
        w1[:] = 0.0
        w1[0, :2] = 1e308
        w1[1, 2:] = rng.normal(0, 1.0, hidden - 2)
    meta = PolicyMeta(
        layers=(LayerMeta(weight="w0", bias="b0", activation=hidden_act),
                LayerMeta(weight="w1", bias="b1", activation="identity")),
        observation_names=spec.names, action_names=names,
    )
    buf = io.BytesIO()
    np.savez(buf, w0=w0, b0=b0, w1=w1, b1=b1)
    return buf.getvalue(), (json.dumps(meta.model_dump(mode="json")) + "\n").encode()


def build_bundle(out: Path, mission, key_dir: Path, hooks_enabled=False, limits=FAST) -> Path:
    """A bundle directory whose policy is :func:`policy_files` seed 0, trusting ``key_dir``."""
    from pipeline.signing import update_files_for_bundle
    from pipeline.training.export import bundle_files, make_manifest, write_bundle
    from schemas.bundle import DownlinkConfig, PolicyMeta, ValidationSummary

    npz, meta_json = policy_files(mission)
    meta = PolicyMeta.model_validate_json(meta_json)
    with np.load(io.BytesIO(npz)) as z:
        arrays = {k: z[k] for k in z.files}
    files = bundle_files(meta, arrays, mission.observation_spec, mission.action_spec,
                         mission.translator_config, DownlinkConfig(health_every_cycles=1000))
    files.update(update_files_for_bundle(hooks_enabled, key_dir, limits))
    manifest = make_manifest(mission.name, files, ValidationSummary(passed=True),
                             mission.observation_spec.size, meta.action_names)
    directory = out / "bundle"
    write_bundle(files, manifest, directory, None)
    return directory


def record(t: float, rate_x_deg_s: float = 0.1) -> dict:
    """One lime telemetry record in the mission's own column names and units."""
    return {
        "TIME_S": t, "ADCS_EST_ROLL": 5.0, "ADCS_EST_PITCH": -3.0, "ADCS_EST_YAW": 40.0,
        "ADCS_RATE_X": rate_x_deg_s, "ADCS_RATE_Y": -0.05, "ADCS_RATE_Z": 0.02,
        "GPS_POS_X": 6878.0 * np.cos(t / 900), "GPS_POS_Y": 6878.0 * np.sin(t / 900),
        "GPS_POS_Z": 0.0, "GPS_VEL_X": -7.6 * np.sin(t / 900), "GPS_VEL_Y": 7.6 * np.cos(t / 900),
        "GPS_VEL_Z": 0.0, "RW1_SPEED": 1200.0, "RW2_SPEED": -800.0, "RW3_SPEED": 300.0,
        "EPS_BATT_V": 7.5, "EPS_BATT_I": 600.0, "EPS_BATT_DIR": 1.0,
        "CSS_SUN_X": 0.0, "CSS_SUN_Y": 0.0, "CSS_SUN_Z": -1.0,
    }


def make(kind, files: dict[str, bytes], bundle: Path, key: Path, out: Path, version: int,
         check: bool = True):
    """Write ``files`` to a scratch dir and build the signed update ``out``.

    ``check=False`` skips the ground's validation: a hostile update the satellite must refuse.
    """
    from schemas.update import KIND_FILES

    scratch = out.with_name(out.name + ".src")
    scratch.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in KIND_FILES[kind]:
        (scratch / name).write_bytes(files[name])
        paths.append(scratch / name)
    from pipeline.signing import make_update

    return make_update(kind, paths, bundle=bundle, key=key, out_dir=out, version=version,
                       check=check)


def drop(update: Path, exchange: Path, name: str | None = None) -> Path:
    """Copy an update directory into the exchange directory (files first, manifest last)."""
    dest = exchange / (name or update.name)
    dest.mkdir(parents=True)
    for p in sorted(update.iterdir(), key=lambda p: p.name == "update.json"):
        (dest / p.name).write_bytes(p.read_bytes())
    return dest


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def make_watcher(kit, clock=None, hooks=False):
    from flight_bundle.bundle import load_bundle
    from flight_bundle.runtime import Runtime
    from flight_bundle.sink import JsonLinesSink
    from flight_bundle.updates.watcher import UpdateWatcher

    bundle = kit["bundle"]
    if hooks:
        bundle = build_bundle(kit["tmp"] / "hooked", kit["mission"], kit["keys"],
                              hooks_enabled=True)
        kit["bundle"] = bundle
    runtime = Runtime(load_bundle(bundle), JsonLinesSink(kit["tmp"] / "outbox"))
    watcher = UpdateWatcher(runtime, kit["exchange"], clock=clock or Clock())
    watcher.restore()
    return runtime, watcher


def events(outbox: Path, kind: str | None = None) -> list[dict]:
    path = outbox / "events.jsonl"
    if not path.exists():
        return []
    out = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [e for e in out if kind is None or e["kind"] == kind]


# -- hostile policy archives (the tests of the satellite and of `pipeline update make`) ------

def npz_bytes(arrays: dict[str, np.ndarray], compressed=True) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def bomb(n_bytes: int, name="w0.npy") -> bytes:
    """A zip bomb: a valid zip whose one ``.npy`` entry of zeros decompresses to ``n_bytes``."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as z, \
            z.open(name, "w", force_zip64=True) as fh:
        header = io.BytesIO()
        np.lib.format.write_array_header_1_0(
            header, {"descr": "<f8", "fortran_order": False, "shape": (n_bytes // 8,)})
        fh.write(header.getvalue())
        chunk, left = bytes(1 << 20), n_bytes // 8 * 8
        while left:
            fh.write(chunk[:left])
            left -= min(left, len(chunk))
    return buf.getvalue()


def hostile_npz(kind: str, mission) -> bytes:
    good, _ = policy_files(mission)
    if kind == "not_zip":
        return b"\x93NUMPY this is not a zip" + bytes(64)
    if kind == "truncated":
        return good[: len(good) // 2]
    if kind == "bomb":
        return bomb(2 * 16 * 1024 * 1024)
    with np.load(io.BytesIO(good)) as z:
        arrays = {k: z[k] for k in z.files}
    if kind == "wrong_shape":
        arrays["w0"] = np.zeros((8, mission.observation_spec.size + 1))
    elif kind == "wrong_dtype":
        arrays["w1"] = arrays["w1"].astype(np.complex128)
    elif kind == "nan":
        arrays["b0"][0] = np.nan
    return npz_bytes(arrays)


REASONS = {"not_zip": "policy.npz: not a zip archive", "truncated": "policy.npz: damaged zip",
           "bomb": "entry 'w0.npy': decompresses past", "wrong_shape": "layers[0]",
           "wrong_dtype": "entry 'w1.npy': dtype", "nan": "array 'b0' holds non-finite"}
