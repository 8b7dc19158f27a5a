"""Where the downlink's bytes go, column by column, and what three candidate predictors would save.

Encodes the six-month lime rollout of ``benchmarks/downlink.py`` (same records, same layout, no
dictionary) and, for every column body the encoder writes, prints per column:

- its marginal cost: how many zstd-3 bytes the body loses when that column's residuals are
  zeroed (the rest of the body kept as it is), per record;
- the mean ``log2(1 + |zigzag residual|)`` of its rows after the two heads (bits per value);
- how often each predictor was chosen (``flight_bundle.downlink.predict`` codes).

Then, on the raw-telemetry bodies, the zstd-3 bytes with candidate predictors in place of the
chosen ones (residuals computed here, not a wire format; coefficients counted at 4 B each):

- roll and yaw deltas wrapped to +-180 deg;
- the attitude propagated from the previous record by the mean of the two records' body rates
  over the 300 s (``[BN]_i = exp(-[w dt x]) [BN]_{i-1}``), residuals wrapped;
- the battery voltage as the delta of its open-circuit part ``V - s I R`` (``s`` the current's
  direction) minus a per-packet fitted ``c (s_i I_i + s_{i-1} I_{i-1})`` (the charge integral).

    .venv/bin/python benchmarks/downlink_columns.py [--cache /tmp/dl182.pkl]
"""

from __future__ import annotations

import os
from collections import defaultdict

import numpy as np
import zstandard
from downlink import (  # benchmarks/downlink.py, same records
    capture_bodies,
    layout_of,
    lime_inputs,
)

D2R = np.pi / 180.0


def _dcm(a):
    r, p, y = a.T
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([cp * cy, cp * sy, -sp, sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, sr * cp,
                     cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp], 1).reshape(-1, 3, 3)


def _rpy(B):
    return np.stack([np.arctan2(B[:, 1, 2], B[:, 2, 2]), -np.arcsin(np.clip(B[:, 0, 2], -1, 1)),
                     np.arctan2(B[:, 0, 1], B[:, 0, 0])], 1)


def _rotation(phi):
    """``exp(-[phi x])`` per row (Rodrigues)."""
    th = np.linalg.norm(phi, axis=1)[:, None, None]
    K = np.zeros((len(phi), 3, 3))
    x, y, z = phi.T
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 0], K[:, 1, 2], K[:, 2, 0], K[:, 2, 1] = -z, y, z, -x, -y, x
    t = np.where(th == 0, 1.0, th)
    return np.eye(3) - np.sin(th) / t * K + (1 - np.cos(th)) / t**2 * (K @ K)


def main() -> None:
    from flight_bundle.downlink import wire

    _, mission, records, config = lime_inputs()
    layout = layout_of(mission, config)
    n = len(records)
    names = {len(s.fields): s for s in layout.streams}
    zc = zstandard.ZstdCompressor(compression_params=wire.tier_compression(config.zstd_level))  # as sent
    bodies = capture_bodies(config, layout, records)
    marginal: dict[str, float] = defaultdict(float)
    bits: dict[str, list[float]] = defaultdict(lambda: [0.0, 0])
    kinds: dict[str, dict[int, int]] = defaultdict(lambda: defaultdict(int))
    total = 0
    for body, (kind, resid, coefs, params), ints, specials, strings, rels, hb in bodies:
        stream = names[ints.shape[1]]
        base = len(zc.compress(body))
        total += base
        u = wire.zigzag(resid)
        for c, f in enumerate(stream.fields):
            r = resid.copy()
            r[:, c] = 0
            marginal[f.name] += base - len(zc.compress(wire.encode_body(
                ints, specials, strings, rels, (kind, r, coefs, params), hb)))
            bits[f.name][0] += float(np.log2(1.0 + u[2:, c].astype(np.float64)).sum())
            bits[f.name][1] += max(len(u) - 2, 0)
            kinds[f.name][int(kind[c])] += 1
    print(f"{n} records, {len(bodies)} column bodies, {total / n:.2f} B/record of zstd-{config.zstd_level} "
          "bodies (no dictionary, packet headers not counted); per column, costliest first:")
    print(f"  {'column':30s} {'marginal B/record':>17s} {'bits/value':>10s}  predictors chosen (code: packets)")
    for name, v in sorted(marginal.items(), key=lambda kv: -kv[1]):
        b, m = bits[name]
        print(f"  {name:30s} {v / n:17.2f} {b / max(m, 1):10.2f}  {dict(sorted(kinds[name].items()))}")

    # candidate predictors on the raw-telemetry tier
    tlm = layout.streams[-1]
    col = {f.name.removeprefix("tlm."): i for i, f in enumerate(tlm.fields)}
    step = {k: tlm.fields[i].step for k, i in col.items()}
    si = {k: tlm.fields[i].si_factor for k, i in col.items()}  # SI value of one unit
    att, rate = ("ADCS_EST_ROLL", "ADCS_EST_PITCH", "ADCS_EST_YAW"), ("ADCS_RATE_X", "ADCS_RATE_Y", "ADCS_RATE_Z")
    turn = round(360.0 / step["ADCS_EST_ROLL"])
    R_ohm = mission.translator_config.battery_internal_resistance_ohm
    dt = mission.episode.decision_interval
    sums: dict[str, int] = defaultdict(int)

    def wrap(x):
        return (x + turn // 2) % turn - turn // 2

    for body, (kind, resid, coefs, params), ints, specials, strings, rels, hb in bodies:
        if ints.shape[1] != len(tlm.fields) or len(ints) < 4:
            continue
        sums["as sent"] += len(zc.compress(body))
        q = {k: ints[:, i] for k, i in col.items()}
        wrapped = resid.copy()
        for k in ("ADCS_EST_ROLL", "ADCS_EST_YAW"):
            d = wrap(np.diff(q[k]))
            wrapped[1, col[k]], wrapped[2:, col[k]] = d[0], d[1:]
        A = np.stack([q[k] * step[k] * D2R for k in att], 1)
        W = np.stack([q[k] * step[k] * D2R for k in rate], 1)
        pred = np.rint(_rpy(_rotation((W[:-1] + W[1:]) / 2 * dt) @ _dcm(A)[:-1]) / D2R / step[att[0]])
        propagated = resid.copy()
        for a, k in enumerate(att):
            propagated[1:, col[k]] = wrap(q[k][1:] - pred[:, a])
        s = np.sign(q["EPS_BATT_DIR"]) * q["EPS_BATT_I"]
        ir = np.rint(s * step["EPS_BATT_I"] * si["EPS_BATT_I"] * R_ohm
                     / (step["EPS_BATT_V"] * si["EPS_BATT_V"])).astype(np.int64)  # [V steps]
        x, y = s[1:] + s[:-1], np.diff(q["EPS_BATT_V"] - ir)
        c = (x * y).sum() / max((x * x).sum(), 1)
        battery = resid.copy()
        battery[1:, col["EPS_BATT_V"]] = y - np.rint(c * x).astype(np.int64)
        for label, r, extra in (("roll/yaw deltas wrapped", wrapped, 0),
                                ("attitude propagated by the rates", propagated, 0),
                                ("battery voltage from its OCV and current", battery, 4)):
            sums[label] += extra + len(zc.compress(wire.encode_body(
                ints, specials, strings, rels, (kind, r, coefs, params), hb)))
    base = sums.pop("as sent")
    print(f"raw-telemetry bodies, zstd {config.zstd_level}: {base / n:.2f} B/record as sent; with a candidate:")
    for label, v in sums.items():
        print(f"  {label:42s} {v / n:6.2f} B/record ({(v - base) / n:+.2f})")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
