"""The layer's settings, resolved and pinned: what a policy file stores and every report names.

A policy flies behind the layer it was measured behind, whatever today's code defaults are: a
policy file stores every setting of the filter and of the detour (``safety_layer``), never
"the defaults", so changing a default in the code changes no shipped policy's flights. Rates
and limits are not settings of the layer but of the pilot (``PilotLimits``): the filter's
persistence and the detour's clocks run at the policy's decision rate, and the filter's box is
the policy's action limit.

``--safety-set KEY=VALUE`` changes one setting for one run: ``KEY`` is a field of
``SafetyParams`` or of ``DetourParams`` (``filter.KEY`` and ``detour.KEY`` say which
explicitly), and ``detour=off`` flies without the detour.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

from rmfcli.errors import ConfigError
from rmfcli.layer.detour import DetourParams
from rmfcli.layer.filter import SafetyParams

# Keys of the settings of files written before the layer was pinned: the layer's rates and
# limits then were copies of the policy's; now they are the policy's own.
_LEGACY_KEYS = ("accel_limit_mps2", "decision_period_s")
_TRUE = ("true", "on", "yes", "1")
_FALSE = ("false", "off", "no", "0")


@dataclass(frozen=True)
class PilotLimits:
    """The policy's rate and action box, which the layer runs at.

    Attributes:
        decision_period_s: time between decisions, seconds (1 / the policy's decision_hz).
        accel_limit_mps2: the action box, m/s² per axis (the policy's action_scale_mps2).
    """

    decision_period_s: float = 0.1
    accel_limit_mps2: float = 1.0

    @classmethod
    def of_policy(cls, metadata: Mapping[str, Any]) -> PilotLimits:
        """The limits of a policy file's (checked) metadata."""
        return cls(
            decision_period_s=1.0 / float(metadata.get("decision_hz", 10)),
            accel_limit_mps2=float(metadata.get("action_scale_mps2", 1.0)),
        )


@dataclass(frozen=True)
class LayerSettings:
    """The safety filter's settings and the detour's (None: no detour)."""

    filter: SafetyParams = field(default_factory=SafetyParams)
    detour: DetourParams | None = field(default_factory=DetourParams)

    def to_dict(self) -> dict[str, Any]:
        """Every setting, resolved: ``{"filter": {...}, "detour": {...} | None}``."""
        return {
            "filter": self.filter.to_dict(),
            "detour": asdict(self.detour) if self.detour is not None else None,
        }

    @classmethod
    def from_dict(cls, data: Any) -> LayerSettings:
        """The settings a policy file pins (``to_dict``'s form), every one present.

        Raises:
            ConfigError: not that form, an unknown or a missing setting, a bad value.
        """
        if not isinstance(data, dict) or set(data) != {"filter", "detour"}:
            raise ConfigError(
                "safety_layer must be a mapping of exactly 'filter' and 'detour' settings"
            )
        filter_ = _complete(SafetyParams, data["filter"], "safety_layer.filter")
        detour = data["detour"]
        return cls(
            filter=SafetyParams.from_dict(filter_),
            detour=None
            if detour is None
            else DetourParams(**_complete(DetourParams, detour, "safety_layer.detour")),
        )

    @classmethod
    def from_legacy(cls, settings: Mapping[str, Any]) -> LayerSettings:
        """The layer of a file written before it was pinned (its ``safety_filter``: filter
        fields over the code's defaults, ``detour`` a switch): resolved against today's
        defaults, the only reading such a file has.

        Raises:
            ConfigError: an unknown setting or a bad value.
        """
        data = {k: v for k, v in settings.items() if k not in _LEGACY_KEYS}
        detour = data.pop("detour", True)
        if not isinstance(detour, bool):
            raise ConfigError(f"safety filter: detour must be true or false, got {detour!r}")
        return cls(SafetyParams.from_dict(data), DetourParams() if detour else None)

    def with_overrides(self, items: Sequence[str]) -> LayerSettings:
        """These settings with ``--safety-set KEY=VALUE`` items applied (module docstring).

        Raises:
            ConfigError: an item without ``=``, an unknown key, a value of the wrong kind or
                outside the setting's limits.
        """
        filter_ = self.filter.to_dict()
        detour = asdict(self.detour) if self.detour is not None else None
        for item in items:
            key, sep, text = item.partition("=")
            key = key.strip()
            if not sep or not key:
                raise ConfigError(
                    f"--safety-set {item!r}: give KEY=VALUE (e.g. stop_distance_m=0.6)"
                )
            group, _, name = key.rpartition(".")
            if key == "detour":
                switch = _switch(text, key)
                detour = (detour or asdict(DetourParams())) if switch else None
                continue
            in_filter = name in filter_ and group in ("", "filter")
            in_detour = name in _names(DetourParams) and group in ("", "detour")
            if not (in_filter or in_detour):
                known = sorted(filter_) + sorted(_names(DetourParams)) + ["detour"]
                raise ConfigError(
                    f"--safety-set: unknown setting {key!r}; settings: {', '.join(known)}"
                )
            if in_filter:
                filter_[name] = _value(text, filter_[name], key)
            else:
                if detour is None:
                    raise ConfigError(
                        f"--safety-set {key}: this layer flies without the detour "
                        "(add detour=on first)"
                    )
                detour[name] = _value(text, detour[name], key)
        try:
            return replace(
                self,
                filter=SafetyParams.from_dict(filter_),
                detour=DetourParams(**detour) if detour is not None else None,
            )
        except ConfigError as err:
            raise ConfigError(f"--safety-set: {err}") from None


def _names(cls: type) -> set[str]:
    return {f.name for f in fields(cls)}


def _complete(cls: type, data: Any, where: str) -> dict[str, Any]:
    if not isinstance(data, dict):
        raise ConfigError(f"{where} must be a mapping of settings")
    names = _names(cls)
    unknown = sorted(set(data) - names)
    missing = sorted(names - set(data))
    if unknown:
        raise ConfigError(f"{where}: unknown setting(s) {', '.join(unknown)}")
    if missing:
        raise ConfigError(
            f"{where} lacks {', '.join(missing)} (a pinned layer names every setting)"
        )
    return dict(data)


def _switch(text: str, key: str) -> bool:
    word = text.strip().lower()
    if word in _TRUE:
        return True
    if word in _FALSE:
        return False
    raise ConfigError(f"--safety-set {key}: give on or off, got {text!r}")


def _value(text: str, current: Any, key: str) -> Any:
    """``text`` read as the kind of ``current`` (a switch, an integer, a number)."""
    if isinstance(current, bool):
        return _switch(text, key)
    try:
        value: Any = int(text) if isinstance(current, int) else float(text)
    except ValueError:
        kind = "an integer" if isinstance(current, int) else "a number"
        raise ConfigError(f"--safety-set {key}: {text!r} is not {kind}") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"--safety-set {key}: must be finite, got {text!r}")
    return value
