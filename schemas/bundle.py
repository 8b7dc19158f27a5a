"""The flight bundle's manifest and runtime settings (unit-free: the onboard side loads them).

A bundle is a directory (or a single-file ``.tar.zst`` archive of it) whose ``manifest.json``
lists the sha256 of every other file. The files are plain JSON and one ``.npz`` of arrays, so
the onboard runtime needs numpy and pydantic alone.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from schemas.specs import Authority, Frozen

#: Bumped when the layout of a bundle changes incompatibly.
BUNDLE_FORMAT = 1

#: The files every bundle carries, by role.
POLICY_ARRAYS = "policy.npz"
POLICY_META = "policy.json"
OBSERVATION_SPEC = "observation_spec.json"
ACTION_SPEC = "action_spec.json"
TRANSLATOR = "translator.json"
INSTRUCTIONS = "instructions.json"
AUTHORITY = "authority.json"
DOWNLINK = "downlink.json"
MANIFEST = "manifest.json"
REQUIRED_FILES = (
    POLICY_ARRAYS,
    POLICY_META,
    OBSERVATION_SPEC,
    ACTION_SPEC,
    TRANSLATOR,
    INSTRUCTIONS,
    AUTHORITY,
    DOWNLINK,
)

Activation = Literal["tanh", "relu", "identity"]


class LayerMeta(Frozen):
    """One dense layer ``y = act(x @ W.T + b)`` of the exported policy network.

    Attributes:
        weight: Key of the weight array (shape ``out x in``) in ``policy.npz``.
        bias: Key of the bias array (shape ``out``) in ``policy.npz``.
        activation: Activation applied after the layer.
    """

    weight: str
    bias: str
    activation: Activation


class LstmLayerMeta(Frozen):
    """One LSTM layer of a recurrent policy (PyTorch's ``nn.LSTM``; gates i, f, g, o).

    Attributes:
        weight_ih: Key of the input weights (``4 * hidden x in``) in ``policy.npz``.
        weight_hh: Key of the recurrent weights (``4 * hidden x hidden``).
        bias: Key of the summed biases ``b_ih + b_hh`` (``4 * hidden``).
    """

    weight_ih: str
    weight_hh: str
    bias: str


class RecurrentMeta(Frozen):
    """The LSTM in front of a recurrent policy's layers (``train.algorithm: recurrent_ppo``).

    Attributes:
        layers: The LSTM layers, input first; ``PolicyMeta.layers`` then run on the last one's
            output.
        hidden_size: Units per LSTM layer.
        steady_steps: The probabilities *at* an input (validation sampling, explanations) are
            those after this many decisions holding the input from the zero state.
    """

    layers: tuple[LstmLayerMeta, ...] = Field(min_length=1)
    hidden_size: int = Field(gt=0)
    steady_steps: int = Field(default=1, gt=0)


PolicyKind = Literal["actor", "q_values", "rule", "recurrent"]


class Condition(Frozen):
    """One precondition on the normalised observation (bounds already divided by the scale).

    Attributes:
        components: Observation component names it reads.
        measure: ``value`` (the one component), ``max_abs`` (the largest ``|component|``) or
            ``norm`` (the Euclidean length of the components).
        low: The measure must be at least this (or None).
        high: The measure must be at most this (or None).
    """

    components: tuple[str, ...] = Field(min_length=1)
    measure: Literal["value", "max_abs", "norm"] = "value"
    low: float | None = None
    high: float | None = None


class ActionMask(Frozen):
    """An action allowed only while all its conditions hold (the mission's ``requires``).

    Attributes:
        action: The action's name.
        conditions: All must hold.
        requires: The precondition as the mission file says it (for events and operators).
    """

    action: str
    conditions: tuple[Condition, ...] = Field(min_length=1)
    requires: str = ""


def holds(x: np.ndarray, idx: np.ndarray, c: Condition) -> np.ndarray:
    """Where :class:`Condition` ``c`` holds, per row of ``x`` ``[..., d]`` (``idx``: the
    positions of ``c.components``)."""
    v = x[..., idx]
    if c.measure == "value":
        v = v[..., 0]
    elif c.measure == "max_abs":
        v = np.abs(v).max(axis=-1)
    else:
        v = np.sqrt(np.sum(v * v, axis=-1))
    ok = np.ones(v.shape, dtype=bool)
    if c.low is not None:
        ok &= v >= c.low
    if c.high is not None:
        ok &= v <= c.high
    return ok


class Masker:
    """Evaluates :class:`ActionMask` rows on normalised observations (numpy only).

    Args:
        masks: The masks.
        observation_names: The observation vector's component names, in order.
        action_names: The actions, in order.
    """

    def __init__(self, masks: tuple[ActionMask, ...], observation_names: tuple[str, ...],
                 action_names: tuple[str, ...]):
        self.masks = masks
        self.n_actions = len(action_names)
        self._rows = []
        for m in masks:
            if m.action not in action_names:
                raise ValueError(f"masks: no action {m.action!r}; have {list(action_names)}")
            conds = []
            for c in m.conditions:
                missing = [n for n in c.components if n not in observation_names]
                if missing:
                    raise ValueError(f"masks[{m.action}]: no observation component(s) {missing}")
                conds.append((np.array([observation_names.index(n) for n in c.components]), c))
            self._rows.append((action_names.index(m.action), conds))

    def __bool__(self) -> bool:
        return bool(self._rows)

    def allowed(self, obs: np.ndarray) -> np.ndarray:
        """Boolean ``[..., n_actions]``: True where the action may be chosen."""
        x = np.asarray(obs, dtype=np.float64)
        out = np.ones((*x.shape[:-1], self.n_actions), dtype=bool)
        for a, conds in self._rows:
            ok = np.ones(x.shape[:-1], dtype=bool)
            for idx, c in conds:
                ok &= holds(x, idx, c)
            out[..., a] = ok
        return out


class RuleThresholds(Frozen):
    """The rule-based policy's thresholds and modes (``flight_bundle.rule.decide``; the twin's
    ``RuleBasedPolicy`` decides with the same code). Fractions are of the battery's capacity
    and of the smallest wheel's momentum capacity.

    Attributes:
        battery_low: Charge (sunlit) below this.
        charge_until: Keep charging up to this.
        wheels_high: Desaturate (sunlit) above this momentum level.
        wheels_critical: Desaturate above this level, even in eclipse.
        desat_until: Keep desaturating down to this level.
        battery_critical: With it set, a sunlit battery below it charges first unless the
            wheels are critical.
        drift, charge, desaturate: Action indices of the three modes.
        payload: Index of the payload action run while its margin holds (or None).
        payload_min_battery: The payload runs only above this charge.
        payload_eclipse: ``reserve``, ``never`` or ``always`` (see ``PayloadMargin``).
        payload_reserve: Charge the longest eclipse at the payload's draw takes.
    """

    battery_low: float
    charge_until: float
    wheels_high: float
    wheels_critical: float
    desat_until: float
    battery_critical: float | None = None
    drift: int = Field(ge=0)
    charge: int = Field(ge=0)
    desaturate: int = Field(ge=0)
    payload: int | None = None
    payload_min_battery: float = 0.0
    payload_eclipse: Literal["reserve", "never", "always"] = "reserve"
    payload_reserve: float = 0.0


class RuleMeta(Frozen):
    """The rule onboard: its thresholds and what it reads from the normalised observation.

    Attributes:
        thresholds: See :class:`RuleThresholds`.
        battery: Observation component of the charge fraction.
        omega: Observation components of the body rate.
        wheels: Observation components of the wheel speed fractions.
        body_inertia: Key of the array (3,) in ``policy.npz``: the diagonal of the body inertia
            times the body-rate scale (times the normalised rate it gives momentum).
        wheel_momentum: Key of the array ``(wheels, 3)`` in ``policy.npz``: the momentum per
            unit of normalised wheel speed.
        wheel_capacity: The smallest wheel's momentum capacity.
        sunlit: The condition that says sunlit.
    """

    thresholds: RuleThresholds
    battery: str
    omega: tuple[str, str, str]
    wheels: tuple[str, ...] = Field(min_length=1)
    body_inertia: str = "rule_body_inertia"
    wheel_momentum: str = "rule_wheel_momentum"
    wheel_capacity: float = Field(gt=0)
    sunlit: Condition


class PolicyMeta(Frozen):
    """How to run the exported policy: its kind, its layers, its action masks.

    ``kind`` ``actor`` (PPO, A2C, MaskablePPO): the layers give logits, the probabilities are
    their softmax. ``q_values`` (DQN): the layers give Q values, the probabilities are
    ``softmax(Q / temperature)`` (the greedy action is the same at any temperature). ``rule``:
    no layers; :class:`RuleMeta` decides, the chosen action has probability 1. ``recurrent``
    (RecurrentPPO): :class:`RecurrentMeta`'s LSTM runs first, carrying a hidden state from one
    decision to the next, and the layers give logits over its output. Masked actions
    (:class:`ActionMask`) get probability 0 in every kind.

    Attributes:
        kind: ``actor`` (default), ``q_values``, ``rule`` or ``recurrent``.
        layers: Hidden layers, then the action-logit layer (activation ``identity``).
        observation_names: Names of the inputs, in the order the first layer expects.
        action_names: Names of the outputs, in the order of the logits.
        obs_mean: Key of a running-mean array in ``policy.npz`` (VecNormalize), or None.
        obs_var: Key of a running-variance array in ``policy.npz``, or None.
        obs_clip: Clip of the normalised observation (VecNormalize ``clip_obs``), or None.
        obs_epsilon: Epsilon added to the variance before the square root.
        temperature: ``q_values`` only: the softmax temperature of the Q values.
        masks: Actions allowed only under conditions on the observation.
        rule: ``rule`` only: the rule's thresholds and inputs.
        recurrent: ``recurrent`` only: the LSTM before the layers.
        algorithm: The ``train.algorithm`` that made it (for operators; not read onboard).
    """

    kind: PolicyKind = "actor"
    layers: tuple[LayerMeta, ...] = ()
    observation_names: tuple[str, ...]
    action_names: tuple[str, ...]
    obs_mean: str | None = None
    obs_var: str | None = None
    obs_clip: float | None = None
    obs_epsilon: float = 1e-8
    temperature: float = Field(default=1.0, gt=0)
    masks: tuple[ActionMask, ...] = ()
    rule: RuleMeta | None = None
    recurrent: RecurrentMeta | None = None
    algorithm: str = "ppo"

    @model_validator(mode="after")
    def _kind_has_its_parts(self) -> PolicyMeta:
        if self.kind == "rule":
            if self.rule is None or self.layers:
                raise ValueError("kind rule: needs rule and no layers")
        elif not self.layers or self.rule is not None:
            raise ValueError(f"kind {self.kind}: needs layers (and no rule)")
        if (self.kind == "recurrent") != (self.recurrent is not None):
            raise ValueError(f"kind {self.kind}: recurrent (the LSTM) is given with kind "
                             "recurrent and only then")
        return self


class AuthoritySettings(Frozen):
    """Which action types the runtime may command on its own.

    Attributes:
        default: Authority of any action not listed (``recommend``: a human approves).
        actions: Per action name, ``recommend`` or ``autonomous``.
    """

    default: Authority = "recommend"
    actions: dict[str, Authority] = {}

    def of(self, action: str) -> Authority:
        return self.actions.get(action, self.default)


class DownlinkConfig(Frozen):
    """The downlink settings the onboard side reads.

    Attributes:
        health_every_cycles: The serve loop writes a health line every this many cycles.
        max_packet_bytes: Largest packet written to the outbox.
        byte_budget_per_pass: Bytes the radio can send per ground pass.
        settings: The mission's whole ``downlink`` section as plain JSON (SI floats, sizes in
            bytes), for the downlink encoder to validate with its own model.
    """

    health_every_cycles: int = Field(default=100, gt=0)
    max_packet_bytes: int = Field(default=1024, gt=64)
    byte_budget_per_pass: int = Field(default=200_000, gt=0)
    settings: dict[str, Any] = {}


class ValidationSummary(Frozen):
    """What the validate stage concluded about the bundled policy.

    Attributes:
        passed: The validation gate's verdict (None when no report was available).
        reasons: Why the gate failed (empty when it passed).
        forced: The bundle was built although the gate failed (``--force``).
        report_sha256: sha256 of the validation report the summary was taken from.
        details: Headline figures copied from the report (survival, sanity cases...).
    """

    passed: bool | None
    reasons: tuple[str, ...] = ()
    forced: bool = False
    report_sha256: str | None = None
    details: dict[str, float | int | str | bool | None] = {}


class BundleManifest(Frozen):
    """``manifest.json``: what a bundle is, where it came from, and the hash of every file.

    Attributes:
        format: Bundle layout version (:data:`BUNDLE_FORMAT`).
        mission: Mission name.
        bundle_version: Version of this bundle (a content hash unless given).
        created_utc: ISO 8601 creation time.
        packages: Versions of the packages that built the bundle.
        validation: Summary of the validation report.
        forced: True when a failing policy was bundled with ``--force``.
        observation_size: Length of the observation vector.
        action_names: The policy's actions, in order.
        files: Relative path -> sha256 hex digest, for every file but the manifest.
        note: Free text (e.g. "ground test copy: all actions autonomous").
    """

    format: int = BUNDLE_FORMAT
    mission: str
    bundle_version: str
    created_utc: str
    packages: dict[str, str]
    validation: ValidationSummary
    forced: bool = False
    observation_size: int = Field(gt=0)
    action_names: tuple[str, ...] = Field(min_length=1)
    files: dict[str, str]
    note: str = ""

    @field_validator("files")
    @classmethod
    def _hex(cls, v: dict[str, str]) -> dict[str, str]:
        for name, digest in v.items():
            if len(digest) != 64 or any(ch not in "0123456789abcdef" for ch in digest):
                raise ValueError(f"files[{name!r}]: expected a sha256 hex digest, got {digest!r}")
            if name.startswith("/") or ".." in name.split("/") or name == MANIFEST:
                raise ValueError(f"files: path {name!r} is not a plain relative bundle path")
        return v
