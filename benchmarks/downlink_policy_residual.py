"""What would the action probabilities cost as residuals against a fixed-point copy of the policy?

A measurement of a design, not a feature: the downlink does not send this. The six-month lime
rollout of ``benchmarks/downlink.py`` (flown by the trained agent by default) is encoded as
usual; every decision-tier body is then encoded again with its probability columns replaced by
their residuals against :class:`FixedPolicy`, a fixed-point copy of the agent's exported numpy
policy evaluated on the *quantised* observation the ground decodes, plus a per-row basis column
(1: a residual, 0: sent in full, when the row has no observation), without the complement and
argmax relations (the action is then sent on its own). Both versions are compressed with zstd
at the mission's level (no dictionary) and compared.

:class:`FixedPolicy` is exact on any machine: inputs and weights are integers small enough that
every product and sum is exact in float64 (so neither BLAS's summation order nor FMA can change
a bit), tanh and exp are integer lookup tables (made with :mod:`decimal` at start-up, the same
on any machine, nothing to ship: :func:`tables`), and the softmax is one correctly rounded
division. The benchmark checks that a whole-rollout
evaluation and a per-window evaluation give the same integers, and times the evaluation over
the six months (what the ground would add to a decode).

    .venv/bin/python benchmarks/downlink_policy_residual.py --cache /tmp/dl182a.pkl
"""

from __future__ import annotations

import os
import time

import numpy as np
import zstandard
from downlink import AGENT, capture_bodies, layout_of, lime_inputs

X_BITS = 16  # fraction bits of the normalised input and of the hidden activations
W_BITS = 18  # fraction bits of the weights
T_BITS = 14  # the tanh table's step is 2**-T_BITS over [-T_MAX, T_MAX]
T_MAX = 8.0
E_BITS = 12  # the exp table's step is 2**-E_BITS over [-E_MAX, 0]
E_MAX = 24.0
E_ONE = 1 << 20  # exp(0) in the table
# (10, 12, 8, 6 bits: -0.64 B/record, 88 % of residuals 0; 14, 16, 12, 10: -0.95, 96 %; these: -0.99, 97 %, with the
# decimal-made tables -0.98, 96.9 %)


def tables() -> tuple[np.ndarray, np.ndarray]:
    """The tanh and exp tables, the same integers on any machine without shipping them: knots
    every 2**-8 (tanh) and 2**-6 (exp) computed with :mod:`decimal` (correctly rounded, in
    software, not libm), the points between them by integer linear interpolation (~0.1 s)."""
    import decimal

    ctx = decimal.Context(prec=40, rounding=decimal.ROUND_HALF_EVEN)
    D = decimal.Decimal

    def fixed(v, scale):
        return int(ctx.multiply(v, D(scale)).to_integral_value(decimal.ROUND_HALF_EVEN))

    def fill(knots, bits):
        f = np.arange(1 << bits, dtype=np.int64)
        lo = knots[:-1, None]
        return np.append((lo + (((knots[1:, None] - lo) * f) >> bits)).ravel(), knots[-1])

    half = [fixed(ctx.subtract(D(1), ctx.divide(D(2), ctx.add(ctx.exp(ctx.divide(D(2 * i), D(256))), D(1)))),
                  2**X_BITS) for i in range(int(T_MAX) * 256 + 1)]  # tanh = 1 - 2 / (exp(2x) + 1), odd
    tanh = fill(np.array([-v for v in half[:0:-1]] + half, np.int64), T_BITS - 8)
    exp = fill(np.array([fixed(ctx.exp(ctx.divide(D(-i), D(64))), E_ONE) for i in range(int(E_MAX) * 64 + 1)],
                        np.int64), E_BITS - 6)
    return tanh.astype(np.float64), exp.astype(np.float64)


class FixedPolicy:
    """A fixed-point copy of a :class:`flight_bundle.inference.NumpyPolicy` (tanh / relu / identity
    layers); :meth:`probs` is a deterministic function of its input's bits."""

    def __init__(self, policy) -> None:
        self.mean, self.std, self.clip = policy._mean, policy._std, policy.meta.obs_clip
        self.layers = []
        for (W, b, _), layer in zip(policy._layers, policy.meta.layers, strict=True):
            self.layers.append((np.rint(W * 2.0**W_BITS), np.rint(b * 2.0 ** (W_BITS + X_BITS)), layer.activation))
        self.tanh, self.exp = tables()
        self.peak = 0.0  # the largest sum of |products| seen: exact while below 2**53

    def probs(self, obs: np.ndarray, track: bool = True) -> np.ndarray:
        """``rows x actions`` probabilities of ``rows x n`` observations (``track``: and the
        largest sum, in :attr:`peak`)."""
        x = np.asarray(obs, dtype=np.float64)
        if self.mean is not None:
            x = (x - self.mean) / self.std
            if self.clip is not None:
                x = np.clip(x, -self.clip, self.clip)
        h = np.rint(x * 2.0**X_BITS)  # integers: every product and sum below is exact
        for W, b, act in self.layers:
            z = h @ W.T + b  # units of 2**-(W_BITS + X_BITS)
            if track:
                self.peak = max(self.peak, float((np.abs(h) @ np.abs(W).T + np.abs(b)).max()))
            if act == "tanh":
                i = np.clip(np.rint(z * 2.0 ** (T_BITS - W_BITS - X_BITS)), -T_MAX * 2**T_BITS, T_MAX * 2**T_BITS)
                h = self.tanh[(i + T_MAX * 2**T_BITS).astype(np.int64)]
            elif act == "relu":
                h = np.rint(np.maximum(z, 0.0) * 2.0**-W_BITS)
            else:
                h = z
        d = h - h.max(axis=1, keepdims=True)  # logits' differences, <= 0
        i = np.minimum(np.rint(-d * 2.0 ** (E_BITS - W_BITS - X_BITS)), E_MAX * 2**E_BITS).astype(np.int64)
        e = self.exp[i]
        return e / e.sum(axis=1, keepdims=True)


def main() -> None:
    from flight_bundle.downlink import predict, wire
    from flight_bundle.inference import NumpyPolicy
    from pipeline.training.export import export_policy
    from pipeline.training.trained import load_trained

    args, mission, records, plain = lime_inputs()
    layout = layout_of(mission, plain)
    trained = load_trained(AGENT)
    policy = NumpyPolicy(*export_policy(trained.model, trained.obs_spec, trained.action_names))
    fixed = FixedPolicy(policy)
    stream = layout.streams[0]
    keys = [f.key for f in stream.fields]
    probs = [i for i, k in enumerate(keys) if k.startswith("probs/")]
    actions = [k.partition("/")[2] for k in (keys[i] for i in probs)]
    cycle = keys.index("cycle")
    step = stream.fields[probs[0]].step
    names = mission.observation_spec.names
    obs_step = plain.observation_step
    have = np.array([bool(r["observation"]) for r in records])
    obs = np.array([[r["observation"].get(n, 0.0) for n in names] if r["observation"] else [0.0] * len(names)
                    for r in records])
    obs_q = np.rint(obs / obs_step) * obs_step  # the observation the ground decodes
    pred = fixed.probs(obs_q)
    spent = []
    for _ in range(5):
        t = time.perf_counter()
        fixed.probs(obs_q, track=False)
        spent.append(time.perf_counter() - t)
    per_window = np.concatenate([fixed.probs(obs_q[i : i + 72]) for i in range(0, len(obs_q), 72)])
    exact = np.array_equal(pred, per_window)
    order = [policy.action_names.index(a) for a in actions]
    q_pred = np.rint(pred[:, order] / step).astype(np.int64)
    float_err = np.abs(policy.probs(obs_q[have])[:, order] - pred[have][:, order]).max() / step
    z = zstandard.ZstdCompressor(compression_params=wire.tier_compression(plain.zstd_level))
    before = after = 0
    zero = total = 0
    for body, _, ints, specials, strings, rels, base in capture_bodies(plain, layout, records):
        if ints.shape[1] != len(stream.fields):
            continue  # another tier's body
        rows = ints[:, cycle]
        basis = have[rows]
        res = ints.copy()
        r = ints[basis][:, probs] - q_pred[rows[basis]]
        res[np.ix_(np.flatnonzero(basis), probs)] = r
        zero += int((r == 0).sum())
        total += r.size
        res = np.column_stack([res, basis.astype(np.int64)])
        kept = tuple(x for x in rels if x.kind not in (predict.COMPLEMENT, predict.ARGMAX))
        b2 = None if base is None else np.append(base, 0)
        before += len(z.compress(body))
        after += len(z.compress(wire.encode_body(res, specials, strings, kept, None, b2)))
    n = len(records)
    print(f"{n} records flown by the {args.flown_by}; decision-tier bodies, zstd {plain.zstd_level}, no dictionary:")
    print(f"  probabilities as sent            {before / n:6.2f} B/record")
    print(f"  as residuals vs the fixed policy {after / n:6.2f} B/record ({(after - before) / n:+.2f})")
    print(f"  residuals that are 0: {zero / max(total, 1):.1%}; the fixed-point policy is within "
          f"{float_err:.2f} probability steps of the float policy; whole-rollout and per-window "
          f"evaluations {'agree bit for bit' if exact else 'DIFFER'}; the largest sum of |products| "
          f"2^{np.log2(fixed.peak):.1f} (exact below 2^53); tables {len(fixed.tanh) + len(fixed.exp)} entries")
    print(f"  evaluating the fixed policy on all {n} rows (what the ground adds to a decode): "
          f"{min(spent) * 1e3:.0f} ms, best of 5")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
