"""Placing policies as data only: an actor's weights and a JSON config, never pickled objects.

A stable-baselines3 zip holds cloudpickled objects (its ``data`` entry: the
spaces, schedules, the policy class), so ``TD3.load`` on a hostile file runs
code.  This module reads and writes a policy without unpickling anything:

* the **safe format**: ``<stem>.pt``, the TD3 actor's ``mu`` network as a
  torch state dict (``{"mu.0.weight": ..., "mu.0.bias": ..., "mu.2.weight":
  ...}``, float32 tensors only; loaded with ``torch.load(weights_only=True)``)
  and ``<stem>.policy.json``, what rebuilds it (:class:`ActorSpec`: the
  observation and action sizes, the hidden layer widths, the activation, the
  action bounds) with the weights file's SHA-256;
* a **user's SB3 zip** (:func:`read_sb3_zip`): its ``policy.pth`` read with
  ``torch.load(weights_only=True)``, the architecture derived from the
  tensors' shapes, and only plain JSON fields of its ``data`` entry looked at
  (nothing ``:serialized:`` is decoded).  What cannot be read that way (a
  custom activation or feature extractor, a non-TD3 policy, objects in
  ``policy.pth``) raises :class:`PolicyUnsafe`, one line;
* ``SHA256SUMS`` files (``sha256sum`` format) for the shipped policies
  (:func:`verify_sha256sums`, :func:`write_sha256sums`).

:class:`ActorPredictor` acts as SB3's TD3 ``predict`` does: the actor's tanh
output in [-1, 1] mapped affinely onto the action bounds (SB3's
``unscale_action``), nothing else.
"""

from __future__ import annotations

import hashlib
import io
import json
import pickle
import re
import warnings
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tamp.errors import TampError

FORMAT = "tamp-place-policy/1"
"""The ``format`` field of a ``.policy.json``."""

CONFIG_SUFFIX = ".policy.json"
WEIGHTS_SUFFIX = ".pt"
SUMS_NAME = "SHA256SUMS"
"""The checksum file next to shipped policies (``<hex>  <name>`` per line, as ``sha256sum`` writes)."""

MAX_MEMBER_BYTES = 64 * 2**20
"""Largest zip member or file read (bytes): a zip bomb or a huge file is refused, not inflated."""
MAX_JSON_BYTES = 4 * 2**20
"""Largest JSON (``data`` entry, ``.policy.json``) read (bytes)."""

ACTIVATIONS = ("relu", "tanh")
"""Hidden-layer activations the safe format knows (SB3's TD3 default is ReLU)."""

GRIPPER_OUTPUTS = (None, "latch")
"""What the last action entry is: the env's closure command as is (None), or a one-time release
(``"latch"``, :class:`skills.placing.goal.GripperLatch`: the goal-conditioned paper formulation)."""

SB3_POLICY_MODULES = ("stable_baselines3.td3.policies",)
"""The ``policy_class.__module__`` of the SB3 zips read safely (TD3 and DDPG use it)."""
_SB3_PLAIN_POLICY_KWARGS = {"net_arch", "n_critics", "share_features_extractor", "normalize_images"}
"""``policy_kwargs`` keys that leave the actor's forward pass a ReLU MLP on the flat observation."""

_MU_KEY = re.compile(r"^mu\.(\d+)\.(weight|bias)$")


class PolicyFileError(TampError):
    """A policy file cannot be used (malformed, wrong shapes, failed integrity check); one line."""


class PolicyUnsafe(PolicyFileError):
    """A policy file cannot be loaded without unpickling objects from it (refused unless trusted)."""


class PolicyTampered(PolicyFileError):
    """A policy file's SHA-256 differs from the one recorded for it."""


@dataclass(frozen=True)
class ActorSpec:
    """What rebuilds a TD3 actor: ``obs_dim`` -> ``hidden`` (``activation``) -> ``action_dim`` (tanh).

    ``action_low``/``action_high`` are the action space's bounds (action
    units; the placing env's: -1..1, the gripper entry 0..1): the tanh output
    ``a`` maps to ``low + 0.5 * (a + 1) * (high - low)``.
    """

    obs_dim: int
    hidden: tuple[int, ...]
    action_dim: int
    action_low: tuple[float, ...]
    action_high: tuple[float, ...]
    activation: str = "relu"
    input_index: tuple[int, ...] | None = None
    input_dim: int | None = None
    gripper: str | None = None

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise PolicyFileError(f"unknown activation {self.activation!r}; known: {', '.join(ACTIVATIONS)}")
        if (self.input_index is None) != (self.input_dim is None):
            raise PolicyFileError("input_index and input_dim go together")
        if self.input_index is not None and self.input_dim is not None:
            if len(self.input_index) != self.obs_dim:
                n = len(self.input_index)
                raise PolicyFileError(f"input_index has {n} entries, the actor takes {self.obs_dim}")
            if self.input_dim < 1 or any(not 0 <= i < self.input_dim for i in self.input_index):
                raise PolicyFileError(f"input_index entries must lie in [0, {self.input_dim})")
        if self.gripper not in GRIPPER_OUTPUTS:
            raise PolicyFileError(f"unknown gripper output {self.gripper!r}; known: latch (or none)")
        if self.obs_dim < 1 or self.action_dim < 1 or any(h < 1 for h in self.hidden):
            raise PolicyFileError(f"layer sizes must be positive: {self.obs_dim}, {self.hidden}, {self.action_dim}")
        if len(self.action_low) != self.action_dim or len(self.action_high) != self.action_dim:
            raise PolicyFileError(f"action bounds must have {self.action_dim} entries")
        lo, hi = np.asarray(self.action_low, dtype=float), np.asarray(self.action_high, dtype=float)
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
            raise PolicyFileError("action bounds must be finite with low < high")

    def layer_shapes(self) -> dict[str, tuple[int, ...]]:
        """The state dict's keys and tensor shapes: ``mu.{2k}.weight`` (out, in), ``mu.{2k}.bias`` (out,)."""
        sizes = [self.obs_dim, *self.hidden, self.action_dim]
        out: dict[str, tuple[int, ...]] = {}
        for k in range(len(sizes) - 1):
            out[f"mu.{2 * k}.weight"] = (sizes[k + 1], sizes[k])
            out[f"mu.{2 * k}.bias"] = (sizes[k + 1],)
        return out

    @property
    def env_obs_dim(self) -> int:
        """The size of the observation the policy is given (``input_dim`` if it picks entries, else ``obs_dim``)."""
        return self.obs_dim if self.input_dim is None else self.input_dim

    def to_json(self) -> dict[str, Any]:
        """The spec's fields for a ``.policy.json``."""
        out: dict[str, Any] = {
            "obs_dim": self.obs_dim,
            "hidden": list(self.hidden),
            "action_dim": self.action_dim,
            "activation": self.activation,
            "output_activation": "tanh",
            "action_low": [float(x) for x in self.action_low],
            "action_high": [float(x) for x in self.action_high],
        }
        if self.input_index is not None:
            out["input_dim"] = self.input_dim
            out["input_index"] = [int(i) for i in self.input_index]
        if self.gripper is not None:
            out["gripper"] = self.gripper
        return out

    @staticmethod
    def from_json(d: Mapping[str, Any]) -> ActorSpec:
        """Parse :meth:`to_json`'s fields; PolicyFileError naming what is wrong."""
        try:
            if d.get("output_activation", "tanh") != "tanh":
                raise PolicyFileError(f"output_activation must be 'tanh', got {d['output_activation']!r}")
            return ActorSpec(
                obs_dim=_int(d["obs_dim"]),
                hidden=tuple(_int(h) for h in d["hidden"]),
                action_dim=_int(d["action_dim"]),
                action_low=tuple(float(x) for x in d["action_low"]),
                action_high=tuple(float(x) for x in d["action_high"]),
                activation=str(d.get("activation", "relu")),
                input_index=None if d.get("input_index") is None else tuple(_int(i) for i in d["input_index"]),
                input_dim=None if d.get("input_dim") is None else _int(d["input_dim"]),
                gripper=None if d.get("gripper") is None else str(d["gripper"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise PolicyFileError(f"bad actor spec: {type(exc).__name__} {exc}") from None


def _int(v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TypeError(f"expected an integer, got {v!r}")
    return v


class ActorPredictor:
    """A TD3 actor rebuilt from weights: ``predict(obs, deterministic=True) -> (action, None)``.

    ``obs``: one observation (``obs_dim``,) or a batch (n, ``obs_dim``);
    the action (``action_dim``,) or (n, ``action_dim``), float32, as SB3's
    ``TD3.predict`` gives it.  ``observation_space``/``action_space`` are
    gymnasium boxes like an SB3 model's (the observation unbounded).
    """

    def __init__(self, spec: ActorSpec, state_dict: Mapping[str, Any], *, name: str = "") -> None:
        # torch loads late: it takes seconds, and only learned policies need it.
        import torch

        check_state_dict(spec, state_dict, name or "policy")
        self.spec = spec
        self.name = name
        act = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}[spec.activation]
        sizes = [spec.obs_dim, *spec.hidden, spec.action_dim]
        layers: list[Any] = []
        for k in range(len(sizes) - 1):
            layers.append(torch.nn.Linear(sizes[k], sizes[k + 1]))
            layers.append(act() if k < len(sizes) - 2 else torch.nn.Tanh())
        mu = torch.nn.Sequential(*layers)
        mu.load_state_dict({k[len("mu.") :]: torch.as_tensor(v) for k, v in state_dict.items()}, strict=True)
        mu.eval()
        self._mu = mu
        self._low = np.asarray(spec.action_low, dtype=np.float32)
        self._high = np.asarray(spec.action_high, dtype=np.float32)
        self._index = None if spec.input_index is None else np.asarray(spec.input_index, dtype=np.intp)

    @property
    def observation_space(self) -> Any:
        """The observations it takes: an unbounded float32 box of ``obs_dim``."""
        from gymnasium import spaces  # gymnasium is light, but only callers comparing spaces need it

        return spaces.Box(-np.inf, np.inf, shape=(self.spec.env_obs_dim,), dtype=np.float32)

    @property
    def action_space(self) -> Any:
        """The actions it gives: the box of the action bounds."""
        from gymnasium import spaces

        return spaces.Box(self._low, self._high, dtype=np.float32)

    def predict(self, observation: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        """The deterministic action(s) for an observation or a batch (TD3's actor has no noise)."""
        import torch

        obs = np.array(observation)
        vectorized = obs.ndim == 2
        n = self.spec.env_obs_dim
        if obs.shape[-1:] != (n,) or obs.ndim not in (1, 2):
            raise ValueError(f"observation of shape {obs.shape}; the policy takes ({n},) or (n, {n})")
        obs = obs.reshape(-1, n)
        if self.spec.input_index is not None:  # the entries the actor reads, in its order
            obs = obs[:, self._index]
        x = torch.as_tensor(obs).float()
        with torch.no_grad():
            a = self._mu(x).cpu().numpy().reshape(-1, self.spec.action_dim)
        a = self._low + (0.5 * (a + 1.0) * (self._high - self._low))  # SB3's unscale_action
        return (a if vectorized else a.squeeze(axis=0)), None


def check_state_dict(spec: ActorSpec, state_dict: Mapping[str, Any], what: str) -> None:
    """PolicyFileError unless ``state_dict`` holds exactly ``spec``'s finite float tensors."""
    import torch

    want = spec.layer_shapes()
    if set(state_dict) != set(want):
        extra = sorted(set(state_dict) - set(want))[:3]
        missing = sorted(set(want) - set(state_dict))[:3]
        raise PolicyFileError(f"{what}: weights do not match the actor spec (extra {extra}, missing {missing})")
    for key, shape in want.items():
        t = state_dict[key]
        if not isinstance(t, torch.Tensor) or t.dtype not in (torch.float32, torch.float64):
            raise PolicyFileError(f"{what}: {key} is not a float tensor")
        if tuple(t.shape) != shape:
            raise PolicyFileError(f"{what}: {key} has shape {tuple(t.shape)}, the spec says {shape}")
        if not bool(torch.isfinite(t).all()):
            raise PolicyFileError(f"{what}: {key} holds non-finite values")


# --------------------------------------------------------------------------- reading bytes safely


def sha256_file(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _read_bounded(path: Path, limit: int) -> bytes:
    try:
        if not path.is_file():
            raise PolicyFileError(f"{path} is not a file")
        if path.stat().st_size > limit:
            raise PolicyFileError(f"{path} is larger than {limit // 2**20} MiB")
        return path.read_bytes()
    except OSError as exc:
        raise PolicyFileError(f"cannot read {path}: {exc.strerror or exc}") from None


def _one_line(exc: BaseException, limit: int = 160) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:limit]}{'...' if len(text) > limit else ''}"


def _torch_load_weights(raw: bytes, what: str) -> dict[str, Any]:
    """``torch.load(weights_only=True)`` of bytes: only tensors and plain containers, no code runs."""
    import torch

    try:
        with warnings.catch_warnings():  # e.g. "Detected pickle protocol 4": the refusal below says what matters
            warnings.simplefilter("ignore")
            obj = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        m = re.search(r"WeightsUnpickler error:\s*(.+?)(?:\n\n|$)", str(exc), re.DOTALL)
        why = " ".join(m.group(1).split())[:100] if m else _one_line(exc, 100)
        raise PolicyUnsafe(f"{what} holds objects other than tensors (refused, nothing unpickled: {why})") from None
    except Exception as exc:  # noqa: BLE001 - torch raises RuntimeError, ValueError, EOFError, ... on bad bytes
        raise PolicyFileError(f"{what} is not a torch weights file ({_one_line(exc, 100)})") from None
    if not isinstance(obj, dict) or not all(isinstance(k, str) for k in obj):
        raise PolicyFileError(f"{what} is not a state dict (a mapping of names to tensors)")
    return obj


def _json_object(raw: bytes, what: str) -> dict[str, Any]:
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise PolicyFileError(f"{what} is not JSON ({_one_line(exc, 80)})") from None
    if not isinstance(obj, dict):
        raise PolicyFileError(f"{what} is not a JSON object")
    return obj


# --------------------------------------------------------------------------- the safe format


def policy_paths(path: str | Path) -> tuple[Path, Path]:
    """(weights ``.pt``, config ``.policy.json``) of a safe-format policy named by either file."""
    p = Path(path)
    if p.name.endswith(CONFIG_SUFFIX):
        stem = p.name[: -len(CONFIG_SUFFIX)]
    elif p.suffix == WEIGHTS_SUFFIX:
        stem = p.stem
    else:
        raise PolicyFileError(f"{p}: a safe policy is a {WEIGHTS_SUFFIX} with its {CONFIG_SUFFIX}")
    return p.with_name(stem + WEIGHTS_SUFFIX), p.with_name(stem + CONFIG_SUFFIX)


def save_policy(
    stem: str | Path, spec: ActorSpec, state_dict: Mapping[str, Any], *, source: Mapping[str, Any] | None = None
) -> tuple[Path, Path]:
    """Write ``<stem>.pt`` and ``<stem>.policy.json``; returns their paths.

    ``state_dict`` holds the ``mu.*`` tensors (:meth:`ActorSpec.layer_shapes`);
    ``source`` (JSON-able) records where they came from.
    """
    import torch

    check_state_dict(spec, state_dict, str(stem))
    weights, config = policy_paths(Path(str(stem) + WEIGHTS_SUFFIX))
    tensors = {
        k: torch.as_tensor(state_dict[k]).detach().to(torch.float32).contiguous().clone() for k in spec.layer_shapes()
    }
    torch.save(tensors, weights)
    doc = {
        "format": FORMAT,
        "algorithm": "td3",
        "weights": weights.name,
        "weights_sha256": sha256_file(weights),
        "actor": spec.to_json(),
        "action_scaling": "action = low + 0.5 * (tanh_output + 1) * (high - low), as SB3's unscale_action",
        "source": dict(source or {}),
    }
    config.write_text(json.dumps(doc, indent=2) + "\n")
    return weights, config


def load_policy_file(path: str | Path) -> ActorPredictor:
    """Load a safe-format policy (either of its files); PolicyFileError/PolicyTampered, one line.

    The weights' SHA-256 must equal the config's ``weights_sha256``.
    """
    weights, config = policy_paths(path)
    doc = _json_object(_read_bounded(config, MAX_JSON_BYTES), str(config))
    if doc.get("format") != FORMAT:
        raise PolicyFileError(f"{config}: format {doc.get('format')!r}, expected {FORMAT!r}")
    if doc.get("weights") != weights.name:
        raise PolicyFileError(f"{config} names weights {doc.get('weights')!r}, not {weights.name!r}")
    spec = ActorSpec.from_json(doc.get("actor") or {})
    raw = _read_bounded(weights, MAX_MEMBER_BYTES)
    digest = hashlib.sha256(raw).hexdigest()
    if digest != doc.get("weights_sha256"):
        raise PolicyTampered(
            f"{weights}: SHA-256 {digest[:12]}... differs from the one in {config.name}; the file was modified"
        )
    state = _torch_load_weights(raw, str(weights))
    return ActorPredictor(spec, state, name=weights.name)


# --------------------------------------------------------------------------- checksums


def read_sha256sums(path: Path) -> dict[str, str]:
    """{file name: hex SHA-256} of a ``sha256sum``-format file."""
    out: dict[str, str] = {}
    for n, line in enumerate(_read_bounded(path, MAX_JSON_BYTES).decode("utf-8", "replace").splitlines(), 1):
        if not line.strip():
            continue
        m = re.fullmatch(r"([0-9a-f]{64}) [ *](\S+)", line.strip())
        if not m:
            raise PolicyFileError(f"{path}:{n}: not '<sha256>  <name>'")
        out[m.group(2)] = m.group(1)
    return out


def verify_sha256sums(directory: Path, names: Iterable[str], sums: str = SUMS_NAME) -> None:
    """PolicyTampered unless each named file in ``directory`` has the SHA-256 recorded in ``sums``."""
    recorded = read_sha256sums(directory / sums)
    for name in names:
        if name not in recorded:
            raise PolicyTampered(f"{directory / name}: no SHA-256 recorded in {sums}")
        digest = sha256_file(directory / name)
        if digest != recorded[name]:
            raise PolicyTampered(
                f"{directory / name}: SHA-256 {digest[:12]}... differs from the one in {sums}; the file was modified"
            )


def write_sha256sums(directory: Path, names: Sequence[str], sums: str = SUMS_NAME) -> Path:
    """Record the named files' SHA-256 in ``directory/sums`` (other entries kept); returns its path."""
    path = directory / sums
    recorded = read_sha256sums(path) if path.is_file() else {}
    recorded = {k: v for k, v in recorded.items() if (directory / k).is_file()}
    for name in names:
        recorded[name] = sha256_file(directory / name)
    path.write_text("".join(f"{recorded[k]}  {k}\n" for k in sorted(recorded)))
    return path


# --------------------------------------------------------------------------- a user's SB3 zip


@dataclass(frozen=True)
class Sb3Actor:
    """What :func:`read_sb3_zip` found: the actor's layer sizes and ``mu.*`` tensors, and plain facts."""

    obs_dim: int
    hidden: tuple[int, ...]
    action_dim: int
    state_dict: dict[str, Any]
    info: dict[str, Any]

    def spec(self, action_low: Sequence[float], action_high: Sequence[float]) -> ActorSpec:
        """The actor's spec with the action bounds (from the env config: the zip's are pickled)."""
        return ActorSpec(self.obs_dim, self.hidden, self.action_dim, tuple(action_low), tuple(action_high))


def read_sb3_zip(path: str | Path, *, dict_obs: bool = False) -> Sb3Actor:
    """Read a stable-baselines3 TD3 zip without unpickling anything.

    ``dict_obs``: also read a ``MultiInputPolicy`` on a Dict of Box
    observations (a goal-conditioned run); ``info["dict_spaces"]`` then lists
    its (key, size) in the order the actor concatenates them (gymnasium's
    sorted keys), read from the space's plain-text repr.

    ``policy.pth`` is loaded with ``torch.load(weights_only=True)``; the
    ``data`` entry is parsed as JSON and only its plain fields are read
    (``policy_class.__module__``, ``policy_kwargs`` when plain, the spaces'
    ``_shape``).  Raises PolicyUnsafe (one line) for what only unpickling
    could rebuild or check: a non-TD3 policy, a custom activation or feature
    extractor, objects in ``policy.pth``; PolicyFileError for a malformed
    file.
    """
    p = Path(path)
    try:
        zf = zipfile.ZipFile(p)
    except (zipfile.BadZipFile, OSError, ValueError) as exc:
        raise PolicyFileError(f"{p} is not an SB3 zip ({_one_line(exc, 80)})") from None
    with zf:
        members = {i.filename: i for i in zf.infolist()}
        for name in ("data", "policy.pth"):
            if name not in members:
                raise PolicyFileError(f"{p} is not an SB3 zip: no {name!r} entry")
            if members[name].file_size > (MAX_JSON_BYTES if name == "data" else MAX_MEMBER_BYTES):
                raise PolicyFileError(f"{p}: entry {name!r} is too large ({members[name].file_size} bytes)")
        try:
            data_raw = zf.read("data")
            pth_raw = zf.read("policy.pth")
            version = (
                zf.read("_stable_baselines3_version").decode("ascii", "replace")[:20]
                if ("_stable_baselines3_version" in members and members["_stable_baselines3_version"].file_size < 100)
                else None
            )
        except (zipfile.BadZipFile, OSError, ValueError, RuntimeError, EOFError) as exc:
            raise PolicyFileError(f"{p}: cannot read the zip ({_one_line(exc, 80)})") from None
    data = _json_object(data_raw, f"{p}: the 'data' entry")
    what = f"{p}: policy.pth"
    state = _torch_load_weights(pth_raw, what)
    _check_sb3_data(p, data)
    mu = {k[len("actor.") :]: v for k, v in state.items() if k.startswith("actor.")}
    if not mu or any(not _MU_KEY.match(k) for k in mu):
        odd = sorted(k for k in mu if not _MU_KEY.match(k))[:2]
        raise PolicyUnsafe(
            f"{p}: the actor is not a plain TD3 MLP ({'entries ' + ', '.join(odd) if odd else 'no actor.mu weights'})"
        )
    layers = sorted({int(_MU_KEY.match(k).group(1)) for k in mu})  # type: ignore[union-attr]
    if layers != list(range(0, 2 * len(layers), 2)):
        raise PolicyUnsafe(f"{p}: the actor's layers are {layers}, not a Linear/activation stack")
    try:
        shapes = [tuple(mu[f"mu.{i}.weight"].shape) for i in layers]
    except (KeyError, AttributeError):
        raise PolicyFileError(f"{p}: the actor's weights are incomplete") from None
    if any(len(s) != 2 for s in shapes) or any(shapes[k + 1][1] != shapes[k][0] for k in range(len(shapes) - 1)):
        raise PolicyFileError(f"{p}: the actor's layer shapes {shapes} do not chain")
    obs_dim, action_dim, hidden = shapes[0][1], shapes[-1][0], tuple(s[0] for s in shapes[:-1])
    dict_spaces: list[tuple[str, int]] | None = None
    for key in ("observation_space", "action_space"):
        space = data.get(key)
        want = [obs_dim] if key == "observation_space" else [action_dim]
        if isinstance(space, dict):
            if dict_obs and key == "observation_space" and "spaces.dict.Dict" in str(space.get(":type:", "")):
                dict_spaces = _dict_space_sizes(p, space.get("spaces"))
                if sum(n for _, n in dict_spaces) != obs_dim:
                    raise PolicyFileError(f"{p}: its observation Dict {dict_spaces} does not add up to {obs_dim}")
                continue
            if "Box" not in str(space.get(":type:", "")):
                raise PolicyUnsafe(f"{p}: its {key} is not a Box")
            if "_shape" in space and space["_shape"] != want:
                raise PolicyFileError(f"{p}: its {key} has shape {space['_shape']}, the actor's weights {want}")
    arch = (data.get("policy_kwargs") or {}).get("net_arch") if isinstance(data.get("policy_kwargs"), dict) else None
    if isinstance(arch, dict):
        arch = arch.get("pi")
    if arch is not None and list(arch) != list(hidden):
        raise PolicyFileError(f"{p}: policy_kwargs say net_arch {arch}, the actor's weights {list(hidden)}")
    info: dict[str, Any] = {
        "sb3_version": version,
        "num_timesteps": data.get("num_timesteps") if isinstance(data.get("num_timesteps"), int) else None,
    }
    if dict_spaces is not None:
        info["dict_spaces"] = [list(x) for x in dict_spaces]
    return Sb3Actor(obs_dim, hidden, action_dim, dict(mu), info)


_DICT_ENTRY = re.compile(r"'(\w+)': Box\([^()]*\((\d+),\),\s*float32\)")


def _dict_space_sizes(p: Path, text: Any) -> list[tuple[str, int]]:
    """(key, size) of a Dict of 1-D float32 Boxes from SB3's plain repr of its ``spaces``, in that order."""
    if not isinstance(text, str):
        raise PolicyUnsafe(f"{p}: its observation Dict has no plain description")
    found = _DICT_ENTRY.findall(text)
    if not found or text.count("Box(") != len(found):
        raise PolicyUnsafe(f"{p}: its observation Dict is not of 1-D float32 boxes")
    return [(k, int(n)) for k, n in found]


def _check_sb3_data(p: Path, data: Mapping[str, Any]) -> None:
    """PolicyUnsafe unless the plain fields of ``data`` say: a TD3 policy whose actor is a ReLU MLP."""
    pc = data.get("policy_class")
    module = pc.get("__module__") if isinstance(pc, dict) else None
    if module not in SB3_POLICY_MODULES:
        raise PolicyUnsafe(f"{p}: policy class from {module!r}, not a TD3 policy; only unpickling could load it")
    kw = data.get("policy_kwargs", {})
    if not isinstance(kw, dict) or ":serialized:" in kw:
        raise PolicyUnsafe(f"{p}: its policy_kwargs are pickled objects (a custom activation or extractor?)")
    odd = sorted(set(kw) - _SB3_PLAIN_POLICY_KWARGS)
    if odd:
        raise PolicyUnsafe(f"{p}: policy_kwargs {odd} change the actor in ways only unpickling could rebuild")


def convert_sb3_zip(
    src: str | Path, stem: str | Path, action_low: Sequence[float], action_high: Sequence[float]
) -> tuple[Path, Path]:
    """Write a TD3 zip's actor in the safe format (``<stem>.pt`` + ``<stem>.policy.json``), unpickling nothing.

    ``action_low``/``action_high``: the env's action bounds (the zip's own are pickled).
    Returns the two paths; PolicyUnsafe/PolicyFileError as :func:`read_sb3_zip`.
    """
    src = Path(src)
    actor = read_sb3_zip(src)
    source = {"sb3_zip": src.name, "sb3_zip_sha256": sha256_file(src), **actor.info}
    return save_policy(stem, actor.spec(action_low, action_high), actor.state_dict, source=source)
