"""The layer as part of the pilot: pinned settings that today's defaults do not change, the
overrides of --safety-set, provenance, and the layer behind pilots that try to crash."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import pytest

from rmfcli.errors import ConfigError, PolicyError
from rmfcli.features import FeatureParams
from rmfcli.layer.adversaries import adversary
from rmfcli.layer.filter import SafetyParams
from rmfcli.layer.pilot import FilteredController
from rmfcli.layer.settings import LayerSettings
from rmfcli.policies import shipped_policy


def test_changing_a_layer_default_changes_no_shipped_policys_flight(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The shipped file pins every setting: with the code's defaults changed, the spec's layer
    and a flight's actions are the same bytes as before."""
    from rmfcli.evaluate import controller_spec

    obs = np.zeros(30, dtype=np.float32)
    obs[:3] = (3.0, 0.5, 0.2)
    obs[6:] = 20.0
    obs[6 + 1] = 0.7  # a wall ahead, inside every stop distance tried below
    before = controller_spec(shipped_policy("oa"), None)
    actions_before = [before.make()(obs) for _ in range(3)]
    defaults = list(SafetyParams.__init__.__defaults__ or ())
    names = [f.name for f in dataclasses.fields(SafetyParams)]
    defaults[names.index("stop_distance_m")] = 0.9
    defaults[names.index("brake_mps2")] = 0.2
    monkeypatch.setattr(SafetyParams.__init__, "__defaults__", tuple(defaults))
    assert SafetyParams().stop_distance_m == 0.9  # the defaults did change
    after = controller_spec(shipped_policy("oa"), None)
    assert after.layer == before.layer
    assert after.layer is not None and after.layer.filter.stop_distance_m == 0.5
    np.testing.assert_array_equal([after.make()(obs) for _ in range(3)], actions_before)


def test_safety_set_changes_one_setting_and_refuses_the_rest() -> None:
    layer = LayerSettings().with_overrides(["stop_distance_m=0.6", "detour.stall_s=3"])
    assert layer.filter.stop_distance_m == 0.6 and layer.detour is not None
    assert layer.detour.stall_s == 3.0
    assert LayerSettings().with_overrides(["detour=off"]).detour is None
    for bad in ["stop_distance_m", "nope=1", "stop_distance_m=nan", "sweeps=2.5", "edges=2"]:
        with pytest.raises(ConfigError, match="safety-set"):
            LayerSettings().with_overrides([bad])


def test_a_pinned_layer_must_name_every_setting() -> None:
    full = LayerSettings().to_dict()
    assert LayerSettings.from_dict(full) == LayerSettings()
    partial = {"filter": dict(full["filter"]), "detour": full["detour"]}
    del partial["filter"]["stop_distance_m"]
    with pytest.raises(ConfigError, match="lacks stop_distance_m"):
        LayerSettings.from_dict(partial)


def test_the_report_names_the_bytes_that_flew() -> None:
    from rmfcli.evaluate import controller_spec

    path = shipped_policy("oa")
    block = controller_spec(path, None).provenance(seed=3, lidar_noise=None)
    assert block["policy_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert block["safety_layer"] == LayerSettings.from_dict(block["safety_layer"]).to_dict()
    assert block["seed"] == 3 and block["rmfcli"]


def test_the_bundle_flies_its_stage4_actor_for_a_narrow_sensor() -> None:
    from rmfcli.evaluate import controller_spec

    wide = controller_spec(shipped_policy("oa"), None, sensor_elevation_max_deg=22.5)
    narrow = controller_spec(shipped_policy("oa"), None, sensor_elevation_max_deg=15.0)
    assert (wide.variant, narrow.variant) == ("confined", "stage4")
    obs = np.zeros(30, dtype=np.float32)
    obs[:3] = (2.0, -1.0, 0.5)
    obs[6:] = 3.0
    bare_wide = controller_spec(shipped_policy("oa"), None, safety_filter="off")
    bare_narrow = controller_spec(
        shipped_policy("oa"), None, safety_filter="off", sensor_elevation_max_deg=15.0
    )
    assert not np.allclose(bare_wide.make()(obs), bare_narrow.make()(obs))


@pytest.mark.parametrize("name", ["nearest-return", "random"])
def test_a_pilot_that_tries_to_crash_is_kept_off_the_rock(name: str) -> None:
    """In a generated tunnel, bare, the pilot hits rock within seconds; behind the layer it
    does not, over the same episode."""
    from rmfcli.flight import fly_episode
    from rmfcli.sim.env import RmfEnv
    from rmfcli.sim.generate import generate_world

    world = generate_world("tunnel", 1_000_001, 0.2)
    features = FeatureParams()
    outcomes = {}
    for layer in (None, LayerSettings()):
        pilot = adversary(name, features, seed=5)
        flown = pilot if layer is None else FilteredController(pilot, features, layer)
        env = RmfEnv(world=world, episode_s=2.0, spawn_jitter_m=0.0)
        try:
            outcomes[layer is not None] = fly_episode(env, flown, seed=11)
        finally:
            env.close()
    assert outcomes[False].collision
    assert not outcomes[True].collision


def test_a_bundles_variant_extracts_as_a_policy_of_its_own(tmp_path: Path) -> None:
    from rmfcli.rl.policy_file import extract_variant, layer_of, load_policy

    out = extract_variant(shipped_policy("oa"), "stage4", tmp_path / "stage4.pt")
    policy = load_policy(out)
    assert policy.metadata["stage"] == 4
    assert layer_of(policy.metadata) == layer_of(load_policy(shipped_policy("oa")).metadata)
    with pytest.raises(PolicyError, match=r"no variant 'nope'.*confined, stage4"):
        extract_variant(shipped_policy("oa"), "nope", tmp_path / "x.pt")
    assert not (tmp_path / "x.pt").exists()


def test_the_old_name_still_flies_oa_with_a_note() -> None:
    from click.testing import CliRunner

    from rmfcli.cli import cli

    res = CliRunner().invoke(cli, ["policy", "info", "oa-confined"])
    assert res.exit_code == 0, res.output
    assert "note: --policy oa-confined is now 'oa'" in res.output
    assert str(shipped_policy("oa")) in res.output
