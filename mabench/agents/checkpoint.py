"""Shipped policy checkpoints: weights in safetensors + JSON metadata, loaded without unpickling.

A checkpoint is two files side by side::

    <name>.safetensors   the actor's weights (float32): layer{i}.weight / layer{i}.bias
    <name>.json          metadata: agent, scenario, steps, seed, hyper-parameters, spaces,
                         package versions, git commit, sha256 of the weights file, and what
                         the policy reads and drives (below)

What a policy reads and drives is recorded, and an agent acts as its checkpoint says:

- ``observation_fields``: the observation fields concatenated, in order, into the policy's
  input (e.g. ``["features", "navigation"]``), with ``observation_field_shapes``;
  ``observation_space`` is the concatenated Box. Legacy checkpoints without it read
  ``["features"]``. A field whose layout grew by appending values (``PREFIX_SHAPES``:
  ``navigation`` had nine values in observation contract v2, v3 appended the own speed) is
  read as recorded: a checkpoint that recorded the older shape reads the leading values.
- ``avoidance`` (MPC-RL): the collision rule the policy was trained with (``"published"``,
  ``"plus"``, ``"cautious"`` or ``"none"``). Legacy: ``"cautious"`` (the rule the first
  MPC-RL was trained with, mabench's first rule).
- ``avoidance_options`` (MPC-RL): that rule's parameters at training time (every constructor
  argument), so that a later change of a rule's defaults does not change a shipped policy's
  MPC. Legacy: ``LEGACY_AVOIDANCE_OPTIONS`` of its rule (the ``plus`` rule's time gap was 0.3 s
  when MPC-RL+ was trained).
- ``mpc_options`` (MPC-RL): options of the MPC the policy was trained over that are not its
  defaults (``mabench.training.TRAIN_MPC_OPTIONS``: the solver's cold start after a jump of
  v_ref); its agent uses them. Legacy: none.
- ``v_ref_scaling`` (MPC-RL): ``"speed_limit"``, ``v_ref = 1.5 * speed_limit * (alpha + 1) / 2``
  with the speed limit of the route's first waypoint (``observation["route"][0, 3]``), or
  legacy ``"v_max"``, ``v_ref = 15 (alpha + 1) / 2``.
- ``steps`` (the real training budget), ``train_steps_per_s`` and ``train_wall_time_s``.

Loading checks the hash, the layer shapes and that the observation/action spaces match the
ones the caller expects (for a ``Dict`` observation space: that it holds every recorded field
with the recorded shape), and refuses anything else with a :class:`CheckpointError`.
The actor is SB3's deterministic PPO actor: ``tanh`` hidden layers then a linear head giving
the Gaussian mean, clipped to [-1, 1] (what ``model.predict(obs, deterministic=True)`` does).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mabench._jit import njit
from mabench.errors import MabenchError

FORMAT = "mabench.policy/1"
CHECKPOINT_DIR = os.path.join(os.path.dirname(os.path.dirname(__file__)), "checkpoints")


class CheckpointError(MabenchError):
    """A missing, corrupt or mismatched checkpoint."""


#: what a checkpoint without these keys was trained with (the first shipped checkpoints)
LEGACY_OBSERVATION_FIELDS = ("features",)
LEGACY_AVOIDANCE = "cautious"
LEGACY_V_REF_SCALING = "v_max"
AVOIDANCE_RULES = ("published", "plus", "cautious", "none")
V_REF_SCALINGS = ("speed_limit", "v_max")
#: the rule parameters a checkpoint without ``avoidance_options`` was trained with, where they
#: differ from today's defaults (``mpc_plus``'s time gap left 0.3 s after MPC-RL+ was trained)
LEGACY_AVOIDANCE_OPTIONS: dict[str, dict[str, Any]] = {"plus": {"time_gap": 0.3}}
#: rule parameters added after a checkpoint recorded its ``avoidance_options``, with the value that
#: reproduces the rule it was trained with (off): a recorded rule never takes up a later default
ADDED_AVOIDANCE_OPTIONS: dict[str, dict[str, Any]] = {
    "plus": {"patience": 0.0, "defer_decel": 0.0, "yaw_accel_max": 0.0, "margin_growth": 0.0, "defer_turns": 0.0}
}
#: fields whose layout grew by appending values, and their older shapes: a policy trained on an
#: older shape reads that many leading values (``navigation``: v2 had 9, v3 appended ``speed``)
PREFIX_SHAPES: dict[str, tuple[tuple[int, ...], ...]] = {"navigation": ((9,),)}


def input_prefix(fields, shapes: dict[str, Any] | None) -> dict[str, int]:
    """``{field: n}`` for each of ``fields`` whose recorded shape (``shapes``) is an older layout
    of a grown field (``PREFIX_SHAPES``): the policy reads its first ``n`` values."""
    shapes = shapes or {}
    return {f: math.prod(shapes[f]) for f in fields if f in shapes and tuple(shapes[f]) in PREFIX_SHAPES.get(f, ())}


def observation_fields(meta: dict[str, Any]) -> list[str]:
    """The observation fields a checkpoint's policy reads, in input order."""
    return list(meta.get("observation_fields") or LEGACY_OBSERVATION_FIELDS)


def avoidance(meta: dict[str, Any]) -> str:
    """The collision rule an MPC-RL checkpoint was trained with."""
    return str(meta.get("avoidance") or LEGACY_AVOIDANCE)


def avoidance_options(meta: dict[str, Any]) -> dict[str, Any]:
    """The collision rule's parameters an MPC-RL checkpoint was trained with (lists as tuples)."""
    rule = avoidance(meta)
    if "avoidance_options" in meta:
        options = {**ADDED_AVOIDANCE_OPTIONS.get(rule, {}), **(meta["avoidance_options"] or {})}
    else:
        options = {**ADDED_AVOIDANCE_OPTIONS.get(rule, {}), **LEGACY_AVOIDANCE_OPTIONS.get(rule, {})}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in options.items()}


def mpc_options(meta: dict[str, Any]) -> dict[str, Any]:
    """The MPC options (beyond the rule's) an MPC-RL checkpoint was trained with."""
    return dict(meta.get("mpc_options") or {})


def v_ref_scaling(meta: dict[str, Any]) -> str:
    """How an MPC-RL checkpoint's alpha becomes a reference speed."""
    return str(meta.get("v_ref_scaling") or LEGACY_V_REF_SCALING)


def concat_space(observation_space, fields, prefix: dict[str, int] | None = None) -> Any:
    """The Box of the given fields of a ``Dict`` observation space, concatenated (flattened) in
    order; of a field in ``prefix`` (:func:`input_prefix`) only its first ``prefix[field]`` values."""
    from gymnasium import spaces

    missing = [f for f in fields if f not in observation_space.spaces]
    if missing:
        raise KeyError(missing)
    prefix = prefix or {}
    parts = [(observation_space[f], prefix.get(f)) for f in fields]
    low = np.concatenate([np.broadcast_to(p.low, p.shape).ravel()[:n] for p, n in parts]).astype(np.float32)
    high = np.concatenate([np.broadcast_to(p.high, p.shape).ravel()[:n] for p, n in parts]).astype(np.float32)
    return spaces.Box(low, high, dtype=np.float32)


def policy_input(observation: dict[str, np.ndarray], fields, prefix: dict[str, int] | None = None) -> np.ndarray:
    """The policy's input vector: ``fields`` of one observation, flattened and concatenated
    (float32); of a field in ``prefix`` only its first ``prefix[field]`` values."""
    if prefix:
        return np.concatenate([np.asarray(observation[f], dtype=np.float32).ravel()[: prefix.get(f)] for f in fields])
    if len(fields) == 1:
        return np.asarray(observation[fields[0]], dtype=np.float32).ravel()
    return np.concatenate([np.asarray(observation[f], dtype=np.float32).ravel() for f in fields])


def sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def space_meta(space) -> dict[str, Any]:
    """A JSON description of a Box space (shape, dtype, bounds)."""
    return {
        "type": "Box",
        "shape": list(space.shape),
        "dtype": str(space.dtype),
        "low": np.asarray(space.low).ravel().tolist(),
        "high": np.asarray(space.high).ravel().tolist(),
    }


@dataclass
class MLPActor:
    """A deterministic MLP actor in numpy: tanh hidden layers, linear output, clip to [-1, 1]."""

    weights: list[tuple[np.ndarray, np.ndarray]]
    meta: dict[str, Any]
    _f64: list = field(init=False, repr=False, compare=False)  #: the weights in float64, for ``__call__``
    _prefix: dict = field(init=False, repr=False, compare=False)  #: fields read in an older, shorter layout

    def __post_init__(self) -> None:
        self._prefix = input_prefix(self.fields, self.meta.get("observation_field_shapes"))
        self._f64 = [
            (np.ascontiguousarray(w, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64))
            for w, b in self.weights
        ]

    @property
    def fields(self) -> list[str]:
        """The observation fields the actor reads, in input order."""
        return observation_fields(self.meta)

    def input(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """The actor's input built from an observation dict (the recorded fields, concatenated)."""
        return policy_input(observation, self.fields, self._prefix)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Actions in [-1, 1] of one input (d,) or a batch (n, d), in float64 with a fixed order
        of operations (:func:`_dense`): the same bits on every x86 CPU. (A float32 ``@`` runs
        OpenBLAS's kernel for the CPU, whose summation order differs between CPUs: on a chaotic
        episode a last-bit difference of the action changed the outcome.)"""
        layers = self._f64
        x = np.asarray(x, dtype=np.float64)
        rows = x.reshape(-1, x.shape[-1])
        out = np.empty((rows.shape[0], layers[-1][0].shape[0]))
        for r in range(rows.shape[0]):
            h = np.ascontiguousarray(rows[r])
            for i, (w, b) in enumerate(layers):
                h = _dense(h, w, b, i < len(layers) - 1)
            out[r] = h
        out = np.clip(out, -1.0, 1.0)
        return out.reshape(*x.shape[:-1], out.shape[-1])


@njit
def _dense(h, w, b, squash):
    """``tanh(w @ h + b)`` (or without tanh), each sum in index order, no fused multiply-add
    (numba without fastmath keeps IEEE order), ``tanh`` from the C library."""
    out = np.empty(w.shape[0])
    for i in range(w.shape[0]):
        acc = 0.0
        for j in range(w.shape[1]):
            acc += w[i, j] * h[j]
        acc += b[i]
        out[i] = math.tanh(acc) if squash else acc
    return out


def export_actor(layers: list[tuple[np.ndarray, np.ndarray]], path: str, meta: dict[str, Any]) -> str:
    """Write ``<path>.safetensors`` and ``<path>.json``; returns the JSON path. Atomic per file."""
    from safetensors.numpy import save_file

    from mabench._io import write_atomic, write_json_atomic

    base = path[: -len(".json")] if path.endswith(".json") else path
    tensors = {}
    for i, (w, b) in enumerate(layers):
        tensors[f"layer{i}.weight"] = np.ascontiguousarray(w, dtype=np.float32)
        tensors[f"layer{i}.bias"] = np.ascontiguousarray(b, dtype=np.float32)
    write_atomic(base + ".safetensors", lambda tmp: save_file(tensors, tmp))
    meta = {
        **meta,
        "format": FORMAT,
        "weights": os.path.basename(base) + ".safetensors",
        "sha256": sha256(base + ".safetensors"),
        "layers": [[list(w.shape), list(b.shape)] for w, b in layers],
    }
    write_json_atomic(base + ".json", meta)
    return base + ".json"


def _base(path: str) -> str:
    """A checkpoint's base name from its ``.json``, its ``.safetensors`` or the base itself."""
    for suffix in (".json", ".safetensors"):
        if path.endswith(suffix):
            return path[: -len(suffix)]
    return path


def load_actor(path: str, observation_space=None, action_space=None) -> MLPActor:
    """Load and verify a checkpoint (``.json`` path or base name)."""
    from safetensors import SafetensorError
    from safetensors.numpy import load_file

    if not str(path).strip():
        raise CheckpointError("checkpoint: expected a checkpoint's .json path or base name, got an empty one")
    if os.path.isdir(path):
        raise CheckpointError(
            f"checkpoint {path!r} is a directory; expected a checkpoint's .json path or base name in it"
        )
    base = _base(path)
    meta_path, weights_path = base + ".json", base + ".safetensors"
    if base == path and os.path.isfile(path):  # a file that is neither part of a checkpoint
        raise CheckpointError(
            f"checkpoint {path!r} is not a checkpoint file: expected its .json (e.g. policy.json in a "
            "`mabench train` run directory), its .safetensors, or their base name"
        )

    def require(p):
        if not os.path.exists(p):
            given = "" if p == path else f" (from the checkpoint {path!r} given)"
            raise CheckpointError(f"checkpoint file {p!r} does not exist{given}")

    require(meta_path)
    try:
        with open(meta_path) as fh:
            meta = json.load(fh)
    except (OSError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"checkpoint metadata {meta_path!r} is not valid JSON: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        kind = meta.get("schema") if isinstance(meta, dict) else None
        what = f" (it is a {kind.split('/')[0]} file)" if isinstance(kind, str) and kind.startswith("mabench.") else ""
        raise CheckpointError(
            f"{meta_path!r} is not a policy file{what}: expected format {FORMAT!r} (the policy.json that `mabench "
            f"train` exports), got {got!r}"
        )
    require(weights_path)
    actual = sha256(weights_path)
    if actual != meta.get("sha256"):
        raise CheckpointError(
            f"{weights_path!r} is corrupt or was changed: sha256 {actual[:12]}..., the metadata expects {str(meta.get('sha256'))[:12]}..."
        )
    try:
        tensors = load_file(weights_path)
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{weights_path!r} cannot be read: {exc}") from None
    layers = []
    for i, (ws, bs) in enumerate(meta["layers"]):
        w, b = tensors.get(f"layer{i}.weight"), tensors.get(f"layer{i}.bias")
        if w is None or b is None or list(w.shape) != ws or list(b.shape) != bs:
            raise CheckpointError(f"{weights_path!r}: layer {i} is missing or has the wrong shape")
        layers.append((w, b))
    if observation_space is not None and hasattr(observation_space, "spaces"):
        observation_space = _input_space(meta_path, meta, observation_space)
    for name, space in (("observation_space", observation_space), ("action_space", action_space)):
        if space is None:
            continue
        expected, stored = space_meta(space), meta.get(name)
        if (
            stored is None
            or stored["shape"] != expected["shape"]
            or not np.allclose(stored["low"], expected["low"])
            or not np.allclose(stored["high"], expected["high"])
        ):
            what = f" (fields {observation_fields(meta)})" if name == "observation_space" else ""
            raise CheckpointError(
                f"{meta_path!r} was trained with {name}{what} shape {stored and stored['shape']} "
                f"bounds [{stored and min(stored['low'])}, {stored and max(stored['high'])}], "
                f"but this agent needs shape {expected['shape']} bounds [{min(expected['low'])}, {max(expected['high'])}]"
            )
    return MLPActor(layers, meta)


def _input_space(meta_path: str, meta: dict[str, Any], observation_space) -> Any:
    """The policy-input Box that ``observation_space`` (a ``Dict``) supplies for the checkpoint's
    recorded fields; a :class:`CheckpointError` naming the fields and shapes where it cannot."""
    fields = observation_fields(meta)
    recorded = meta.get("observation_field_shapes") or {}
    available = {k: list(v.shape) for k, v in observation_space.spaces.items()}
    prefix = input_prefix(fields, recorded)
    wrong = [
        f
        for f in fields
        if f not in available or (f in recorded and list(recorded[f]) != available[f] and f not in prefix)
    ]
    if wrong:
        wanted = ", ".join(f"{f} {recorded.get(f, '(shape not recorded)')}" for f in fields)
        has = ", ".join(f"{f} {available[f]}" if f in available else f"{f} (missing)" for f in wrong)
        raise CheckpointError(
            f"{meta_path!r} reads the observation fields [{wanted}], but this observation has {has} "
            f"(it offers {', '.join(f'{k} {v}' for k, v in available.items())}): retrain the policy on "
            f"this observation or use a checkpoint made for it"
        )
    return concat_space(observation_space, fields, prefix)


def default_checkpoint(agent: str) -> str:
    """Path (base name) of the shipped checkpoint of ``agent`` (``ppo``, ``mpc_rl``, ``mpc_rl_plus``)."""
    return os.path.join(CHECKPOINT_DIR, f"{agent}_intersection-hard")


#: built-in agents that act from a shipped checkpoint by default
LEARNED_AGENTS = ("ppo", "mpc_rl", "mpc_rl_plus")


def describe(agent: str, options: dict[str, Any] | None = None) -> dict[str, Any] | None:
    """Which policy an agent with these options acts from: the checkpoint's file, sha256 of
    its weights, training steps and scenario (read from the JSON metadata; the weights' hash is
    verified again when the agent loads). None for agents without a checkpoint (Pure MPC,
    most third-party agents) or when the file is missing (the agent reports that itself)."""
    path = (options or {}).get("checkpoint")
    if path is None and agent in LEARNED_AGENTS:
        path = default_checkpoint(agent)
    if path is None:
        return None
    base = _base(str(path))
    try:
        with open(base + ".json") as fh:
            meta = json.load(fh)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(meta, dict):  # not a checkpoint's metadata (the agent says so when it loads)
        return None
    from mabench.options import cell_id

    k = meta.get("controlled_vehicles")
    scenario_options = meta.get("scenario_options")
    out = {
        "file": os.path.basename(base + ".json"),
        "sha256": meta.get("sha256"),
        "steps": meta.get("steps"),
        "scenario": meta.get("scenario"),
    }
    k = k if isinstance(k, int) and k > 1 else 1
    scenario_options = scenario_options if isinstance(scenario_options, dict) and scenario_options else {}
    if k > 1:
        out["controlled_vehicles"] = k
    if scenario_options:
        out["scenario_options"] = scenario_options
    if k > 1 or scenario_options:  # its training cell is not the plain scenario: <scenario>@k[key=value,...]
        out["trained_on"] = cell_id(str(meta.get("scenario")), k, scenario_options)
    return out
