"""The flight bundle's manifest and runtime settings (unit-free: the onboard side loads them).

A bundle is a directory (or a single-file ``.tar.zst`` archive of it) whose ``manifest.json``
lists the sha256 of every other file. The files are plain JSON and one ``.npz`` of arrays, so
the onboard runtime needs numpy and pydantic alone.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, field_validator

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


class PolicyMeta(Frozen):
    """How to run the exported arrays: layers in order, then a softmax over the actions.

    Attributes:
        layers: Hidden layers, then the action-logit layer (activation ``identity``).
        observation_names: Names of the inputs, in the order the first layer expects.
        action_names: Names of the outputs, in the order of the logits.
        obs_mean: Key of a running-mean array in ``policy.npz`` (VecNormalize), or None.
        obs_var: Key of a running-variance array in ``policy.npz``, or None.
        obs_clip: Clip of the normalised observation (VecNormalize ``clip_obs``), or None.
        obs_epsilon: Epsilon added to the variance before the square root.
    """

    layers: tuple[LayerMeta, ...] = Field(min_length=1)
    observation_names: tuple[str, ...]
    action_names: tuple[str, ...]
    obs_mean: str | None = None
    obs_var: str | None = None
    obs_clip: float | None = None
    obs_epsilon: float = 1e-8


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
