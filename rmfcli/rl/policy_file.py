"""Portable policy files: a TorchScript actor plus the metadata that defines its observation.

``policy.pt`` runs without stable-baselines3: raw observations in, actions in [−1, 1] out (×
``action_scale_mps2`` gives m/s²), normalisation inside. Its metadata (a JSON extra file) holds
the task, the observation layout, the feature parameters, the LiDAR profile, the decision rate,
the preset, stage, steps, seed and package versions. Whatever loads a policy checks that the
observation it will feed is the one the policy was trained on, and refuses it otherwise,
naming the difference.

Loading checks a file before anything flies it (``load_policy``): its metadata against
``METADATA_SCHEMA`` (``check_metadata``: every key present with its type and a sensible
value, the feature parameters exactly those of ``FeatureParams``, the observation size that of
the task), then its shapes by a trial forward pass on a zero observation, which must give one
finite action of 3 numbers. Whatever is wrong is a one-line ``PolicyError``.
"""

from __future__ import annotations

import contextlib
import json
import math
import platform
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from rmfcli.errors import PolicyError, RmfError
from rmfcli.features import FeatureParams

if TYPE_CHECKING:
    from rmfcli.layer.settings import LayerSettings

FORMAT = "rmfcli-policy/1"
METADATA_FILE = "rmfcli.json"

OBSERVATION_LAYOUT = {
    "oa": ["goal_error_world (3, m)", "neg_velocity_world (3, m/s)", "s_pc (N*K, m)"],
    "tracking": ["goal_error_world (3, m)", "neg_velocity_world (3, m/s)", "s_te (1, m)"],
}


# Far beyond any layout rmfcli builds (30 and 7 numbers): a bound that keeps a hostile file's
# trial observation small.
MAX_OBSERVATION_SIZE = 10_000


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return (_is_int(v) or isinstance(v, float)) and math.isfinite(v)


def _is_str_list(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


def _is_str_dict(v: Any) -> bool:
    return isinstance(v, dict) and all(
        isinstance(k, str) and isinstance(x, str) for k, x in v.items()
    )


# key → (test, what it must be). Keys beyond these are allowed (``policy_metadata``'s extra).
METADATA_SCHEMA: dict[str, tuple[Callable[[Any], bool], str]] = {
    "format": (lambda v: v == FORMAT, f"{FORMAT!r}"),
    "task": (
        lambda v: isinstance(v, str) and v in OBSERVATION_LAYOUT,
        " or ".join(OBSERVATION_LAYOUT),
    ),
    "observation_size": (
        lambda v: _is_int(v) and 0 < v <= MAX_OBSERVATION_SIZE,
        f"an integer 1…{MAX_OBSERVATION_SIZE}",
    ),
    "observation_layout": (_is_str_list, "a list of strings"),
    "features": (lambda v: isinstance(v, dict), "a mapping of the feature parameters"),
    "lidar_profile": (lambda v: isinstance(v, str) and bool(v), "a LiDAR profile name"),
    "decision_hz": (lambda v: _is_int(v) and 0 < v <= 1000, "an integer rate 1…1000 Hz"),
    "action_scale_mps2": (
        lambda v: _is_number(v) and v > 0,
        "a positive number of m/s²",
    ),
    "preset": (lambda v: isinstance(v, str), "a preset name"),
    "stage": (lambda v: _is_int(v) and v >= 1, "a stage number ≥ 1"),
    "steps": (lambda v: _is_int(v) and v >= 0, "a step count ≥ 0"),
    "seed": (_is_int, "an integer"),
    "versions": (_is_str_dict, "a mapping of package names to versions"),
}
_FEATURE_TESTS: dict[str, tuple[Callable[[Any], bool], str]] = {
    f.name: (_is_int, "an integer") if f.type in ("int", int) else (_is_number, "a number")
    for f in fields(FeatureParams)
}


def check_metadata(metadata: Any, source: str = "policy") -> FeatureParams:
    """Check a policy file's metadata against ``METADATA_SCHEMA``; return its features.

    Raises:
        PolicyError: one line naming ``source``, the key and what it must be: a missing key,
            one of a wrong type or value, an unknown or missing feature parameter, feature
            values ``FeatureParams`` refuses, an observation size that is not the task's.
    """
    if not isinstance(metadata, dict):
        raise PolicyError(f"{source}: its metadata is not a mapping of keys")
    if metadata.get("format") != FORMAT:
        raise PolicyError(
            f"{source}: a TorchScript file without rmfcli metadata ({FORMAT}); export it with "
            "`rmfcli train`"
        )
    for key, (test, what) in METADATA_SCHEMA.items():
        if key not in metadata:
            raise PolicyError(f"{source}: its metadata lacks {key!r} ({what})")
        if not test(metadata[key]):
            raise PolicyError(
                f"{source}: metadata {key} must be {what}, got {_short(metadata[key])}"
            )
    feats = metadata["features"]
    unknown = sorted(str(k) for k in feats if k not in _FEATURE_TESTS)
    if unknown:
        raise PolicyError(
            f"{source}: unknown feature parameter {', '.join(unknown)} (known: "
            f"{', '.join(_FEATURE_TESTS)})"
        )
    for key, (test, what) in _FEATURE_TESTS.items():
        if key not in feats:
            raise PolicyError(f"{source}: its metadata features lack {key!r} ({what})")
        if not test(feats[key]):
            raise PolicyError(
                f"{source}: metadata features.{key} must be {what}, got {_short(feats[key])}"
            )
    try:
        features = FeatureParams.from_dict(feats)
    except RmfError as err:
        raise PolicyError(f"{source}: metadata features: {err}") from None
    layer_of(metadata, source)
    task = metadata["task"]
    want = 6 + (features.size if task == "oa" else 1)
    if metadata["observation_size"] != want:
        raise PolicyError(
            f"{source}: metadata observation_size {metadata['observation_size']} is not the "
            f"{task} task's {want} ({' + '.join(OBSERVATION_LAYOUT[task])})"
        )
    return features


def layer_of(metadata: dict[str, Any], source: str = "policy") -> LayerSettings | None:
    """The layer a policy flies behind: its pinned ``safety_layer`` (every setting stored);
    for a file written before layers were pinned, its ``safety_filter`` resolved against
    today's defaults (``LayerSettings.from_legacy``); None: it flies bare.

    Raises:
        PolicyError: settings that are not a mapping, unknown, missing or out of range.
    """
    from rmfcli.layer.settings import LayerSettings

    try:
        if metadata.get("safety_layer") is not None:
            return LayerSettings.from_dict(metadata["safety_layer"])
        legacy = metadata.get("safety_filter")
        if legacy is None:
            return None
        if not isinstance(legacy, dict):
            raise PolicyError(
                f"{source}: metadata safety_filter must be a mapping of settings or null, "
                f"got {_short(legacy)}"
            )
        return LayerSettings.from_legacy(legacy)
    except (RmfError, TypeError) as err:
        if isinstance(err, PolicyError):
            raise
        raise PolicyError(f"{source}: metadata {err}") from None


def _short(value: Any) -> str:
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 40 else text[:37] + '…'}"


def package_versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for name in (
        "rmfcli",
        "torch",
        "stable-baselines3",
        "gymnasium",
        "numpy",
        "pybullet",
        "open3d",
    ):
        with contextlib.suppress(PackageNotFoundError):
            out[name] = version(name)
    return out


def policy_metadata(
    *,
    task: str,
    features: FeatureParams,
    lidar_profile: str,
    decision_hz: int,
    action_scale_mps2: float,
    observation_size: int,
    preset: str,
    stage: int,
    steps: int,
    seed: int,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "task": task,
        "observation_size": observation_size,
        "observation_layout": OBSERVATION_LAYOUT[task],
        "features": features.to_dict(),
        "lidar_profile": lidar_profile,
        "decision_hz": decision_hz,
        "action_scale_mps2": action_scale_mps2,
        "preset": preset,
        "stage": stage,
        "steps": steps,
        "seed": seed,
        "versions": package_versions(),
        **(extra or {}),
    }


def save_policy(module: Any, metadata: dict[str, Any], path: str | Path) -> Path:
    """Write a TorchScript module and its metadata atomically."""
    import torch

    from rmfcli.outputs import atomic_path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        torch.jit.save(
            module, str(tmp), _extra_files={METADATA_FILE: json.dumps(metadata, indent=2)}
        )
    return path


@dataclass
class Policy:
    """A loaded policy: call it with (obs,) or (B, obs) float32 observations."""

    module: Any
    metadata: dict[str, Any]
    path: Path
    variant: str | None = None

    @property
    def task(self) -> str:
        return str(self.metadata["task"])

    @property
    def features(self) -> FeatureParams:
        return FeatureParams.from_dict(self.metadata["features"])

    def __call__(self, observation: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.float32]:
        import torch

        obs = np.asarray(observation, dtype=np.float32)
        batch = obs.reshape(-1, obs.shape[-1])
        with torch.no_grad():
            out = self.module(torch.from_numpy(batch)).numpy()
        return out.reshape((*obs.shape[:-1], 3))

    def reset(self) -> None:
        """The actor is stateless."""

    def check_compatible(
        self, task: str, features: FeatureParams | None = None, source: str = "this run"
    ) -> None:
        """Refuse the policy if ``task`` / ``features`` differ from what it was trained on.

        Raises:
            PolicyError: naming both sides of every difference.
        """
        diffs = []
        if self.task != task:
            diffs.append(f"task {self.task} (policy) vs {task} ({source})")
        if task == "oa" and features is not None:
            mine = self.metadata["features"]
            for key, value in features.to_dict().items():
                if mine.get(key) != value:
                    diffs.append(f"{key} {mine.get(key)} (policy) vs {value} ({source})")
        if diffs:
            raise PolicyError(
                f"policy {self.path} was trained on other observations: {'; '.join(diffs)} — "
                "use a policy trained with these settings, or change the settings to the policy's"
            )


def load_policy(path: str | Path) -> Policy:
    """Load a ``policy.pt`` and check it (module doc): metadata, then a trial forward pass.

    Raises:
        PolicyError: for a missing file, one that is no rmfcli policy, metadata that breaks
            the schema, or a module that fails on, or does not fit, its observation.
    """
    import torch

    from rmfcli.policies import SHIPPED

    path = Path(path)
    if path.is_dir():
        raise PolicyError(
            f"{path}: a folder, not a policy file (give its policy.pt, or name a shipped one: "
            f"{', '.join(SHIPPED)})"
        )
    if not path.is_file():
        raise PolicyError(
            f"{path}: no such policy file (train one with `rmfcli train`, or name a shipped "
            f"one: {', '.join(SHIPPED)})"
        )
    # A 2-layer MLP on one observation: intra-op threads only add synchronisation (measured
    # 23 µs a call on one thread against 7.7 ms on two while the other core was busy).
    torch.set_num_threads(1)
    extra = {METADATA_FILE: ""}
    try:
        module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    except Exception as err:  # torch raises RuntimeError / ValueError / pickle errors alike
        raise PolicyError(f"{path}: not a TorchScript policy file ({type(err).__name__})") from None
    text = extra[METADATA_FILE]
    try:
        metadata = json.loads(text) if text else {}
    # ValueError: not JSON, not UTF-8, or an integer past Python's 4,300 digits.
    except (ValueError, RecursionError) as err:
        raise PolicyError(
            f"{path}: its rmfcli metadata ({METADATA_FILE}) is not readable JSON "
            f"({type(err).__name__}); export the policy again with `rmfcli train`"
        ) from None
    check_metadata(metadata, str(path))
    module.eval()
    policy = Policy(module=module, metadata=metadata, path=path)
    size = int(metadata["observation_size"])
    _trial_forward(module, size, path)
    # TorchScript's profiling executor optimises a module over its first calls (tens of ms
    # each); run them here so that no flight counts them as decision time.
    for _ in range(3):
        policy(np.zeros((1, size), dtype=np.float32))
        policy(np.zeros(size, dtype=np.float32))
    return policy


def choose_variant(policy: Policy, sensor_elevation_max_deg: float | None) -> Policy:
    """The variant of a policy bundle that flies a sensor whose vertical field ends at
    ``sensor_elevation_max_deg`` (None: the policy's own LiDAR profile): the first of the
    bundle's ``variants`` whose ``sensor_elevation_below_deg`` lies above it, else the bundle's
    main actor. A file that is no bundle is its own only variant.

    A bundle is one policy file: the main actor with its metadata, and each other variant's
    whole policy file stored inside it (``save_bundle``), so one name and one SHA-256 name
    what flies, and the variant is chosen from the sensor, not by the user.

    Raises:
        PolicyError: a variant entry that is malformed, or whose file is missing or broken.
    """
    variants = policy.metadata.get("variants") or []
    main = policy.metadata.get("variant")
    own = policy if policy.variant is not None or main is None else _named(policy, str(main))
    if sensor_elevation_max_deg is None:
        return own
    for entry in variants:
        below = entry.get("sensor_elevation_below_deg") if isinstance(entry, dict) else None
        if not (isinstance(below, int | float) and isinstance(entry.get("file"), str)):
            raise PolicyError(f"{policy.path}: a malformed variant entry {_short(entry)}")
        if sensor_elevation_max_deg < float(below):
            return _load_variant(policy, entry)
    return own


def _named(policy: Policy, name: str) -> Policy:
    return Policy(module=policy.module, metadata=policy.metadata, path=policy.path, variant=name)


def _load_variant(bundle: Policy, entry: dict[str, Any]) -> Policy:
    import io

    import torch

    name = str(entry.get("name", entry["file"]))
    extra = {METADATA_FILE: ""}
    outer = {str(entry["file"]): ""}
    torch.jit.load(str(bundle.path), map_location="cpu", _extra_files=outer)
    data = outer[str(entry["file"])]
    if not data:
        raise PolicyError(f"{bundle.path}: its variant {name!r} is missing from the file")
    try:
        module = torch.jit.load(
            io.BytesIO(data if isinstance(data, bytes) else data.encode()),
            map_location="cpu",
            _extra_files=extra,
        )
        metadata = json.loads(extra[METADATA_FILE])
    except Exception as err:  # the variant's bytes are the file's: any failure is the file's
        raise PolicyError(
            f"{bundle.path}: its variant {name!r} is no policy ({type(err).__name__})"
        ) from None
    check_metadata(metadata, f"{bundle.path} (variant {name})")
    module.eval()
    size = int(metadata["observation_size"])
    _trial_forward(module, size, bundle.path)
    policy = Policy(module=module, metadata=metadata, path=bundle.path, variant=name)
    for _ in range(3):  # as load_policy: the profiling executor's first calls
        policy(np.zeros((1, size), dtype=np.float32))
    return policy


def extract_variant(bundle: str | Path, name: str, path: str | Path) -> Path:
    """Write variant ``name`` of a policy bundle as the policy file it was bundled from
    (``save_bundle`` stores it whole): to train from it (``train --init``) or fly it alone.

    Raises:
        PolicyError: no such variant (naming those there are), or a broken bundle.
    """
    from rmfcli.outputs import atomic_path

    policy = load_policy(bundle)
    entries = [e for e in policy.metadata.get("variants") or [] if isinstance(e, dict)]
    names = [str(policy.metadata.get("variant", "the main actor"))] + [
        str(e.get("name")) for e in entries
    ]
    chosen = [e for e in entries if e.get("name") == name]
    if not chosen:
        raise PolicyError(
            f"{bundle}: no variant {name!r} inside it to extract (variants: {', '.join(names)})"
        )
    _load_variant(policy, chosen[0])  # checked like any policy before it is written
    import torch

    outer = {str(chosen[0]["file"]): ""}
    torch.jit.load(str(policy.path), map_location="cpu", _extra_files=outer)
    data = outer[str(chosen[0]["file"])]
    path = Path(path)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


def save_bundle(
    main: str | Path,
    main_name: str,
    variants: list[tuple[str, str | Path, float]],
    path: str | Path,
    note: str = "",
) -> Path:
    """Write a policy bundle (``choose_variant``): the policy file ``main`` as its main actor
    (variant ``main_name``) and, for each (name, file, sensor_elevation_below_deg), that whole
    policy file inside it. Every variant must take the main actor's observation.

    Raises:
        PolicyError: a file that is no policy, or a variant of another observation.
    """
    import torch

    from rmfcli.outputs import atomic_path
    from rmfcli.provenance import sha256_of

    head = load_policy(main)
    entries = []
    extra: dict[str, Any] = {}
    for name, file, below in variants:
        other = load_policy(file)
        other.check_compatible(head.task, head.features, source=f"bundle {main_name}")
        key = f"variants/{name}.pt"
        extra[key] = Path(file).read_bytes()
        entries.append(
            {
                "name": name,
                "file": key,
                "sha256": sha256_of(file),
                "sensor_elevation_below_deg": float(below),
                "stage": other.metadata["stage"],
            }
        )
    metadata = {**head.metadata, "variant": main_name, "variants": entries}
    if note:
        metadata["bundle_note"] = note
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.jit.save(
            head.module,
            str(tmp),
            _extra_files={METADATA_FILE: json.dumps(metadata, indent=2), **extra},
        )
    return path


def _trial_forward(module: Any, size: int, path: Path) -> None:
    """One forward pass on a (1, size) zero observation: it must give (1, 3) finite actions."""
    import torch

    try:
        with torch.no_grad():
            out = module(torch.zeros((1, size), dtype=torch.float32))
    # The module is the file's code: whatever it raises is the file's fault, reported as such.
    except Exception as err:
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        why = lines[-1] if lines else type(err).__name__
        raise PolicyError(
            f"{path}: the policy fails on an observation of {size} numbers, the size its "
            f"metadata gives ({why})"
        ) from None
    if not isinstance(out, torch.Tensor):
        raise PolicyError(
            f"{path}: the policy returns {type(out).__name__}, not a tensor of actions"
        )
    if tuple(out.shape) != (1, 3):
        raise PolicyError(
            f"{path}: the policy maps a (1, {size}) observation to shape {tuple(out.shape)}, "
            "not to (1, 3) actions"
        )
    if not bool(torch.isfinite(out).all()):
        raise PolicyError(f"{path}: the policy returns non-finite actions on a zero observation")
