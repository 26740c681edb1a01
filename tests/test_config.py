"""Typed configs: strict overrides, validation, JSON round trip, docs per field."""
import dataclasses

import pytest

from jaxemg import config as C
from jaxemg.posture.config import PostureEnvConfig, RewardScales


def test_override_nested_and_types():
    cfg = PostureEnvConfig()
    out = C.apply_overrides(cfg, ["reward.scales.reach=2.5", "episode_length=100", "task=stance",
                                  "randomization.kp_scale=(0.9, 1.1)", "randomization.enabled=false"])
    assert out.reward.scales.reach == 2.5 and out.episode_length == 100 and out.task == "stance"
    assert out.randomization.kp_scale == (0.9, 1.1) and out.randomization.enabled is False
    assert cfg.reward.scales.reach == RewardScales().reach  # the original is untouched (frozen)


def test_bare_none_is_a_string_for_string_fields():
    from jaxemg.policy.config import InjectorConfig, tiny_config

    cfg = tiny_config()
    assert C.override(cfg, "injector.injected=none").injector.injected == "none"
    assert C.override(cfg, "injector.injected=(1, 2)").injector.injected == (1, 2)
    assert C.override(cfg, "injector.early_blocks=none").injector.early_blocks is None   # int | None: None
    assert InjectorConfig().early_blocks is None


def test_tuples_of_bare_words():
    from jaxemg.policy.training import PolicyTrainConfig

    cfg = PolicyTrainConfig()
    assert C.override(cfg, "tasks=(banana_to_bowl,)").tasks == ("banana_to_bowl",)
    assert C.override(cfg, "tasks=(banana_to_bowl, bottle_to_basket)").tasks == ("banana_to_bowl", "bottle_to_basket")
    with pytest.raises((C.ConfigError, ValueError), match="walk"):
        C.override(cfg, "tasks=(banana_to_bowl, walk)")


@pytest.mark.parametrize("assignment, message", [
    ("reward.scales.reech=1", "did you mean reach"),
    ("nonsense=1", "unknown config key 'nonsense'"),
    ("episode_length=abc", "expected an integer"),
    ("task=walk", "not one of"),
    ("randomization.kp_scale=(1.2, 0.8)", "low 1.2 > high 0.8"),
    ("physics.ctrl_dt=0.021", "not a multiple"),
    ("episode_length", "key=value"),
    ("episode_length.x=1", "not a config section"),
])
def test_bad_overrides_name_the_problem(assignment, message):
    with pytest.raises(C.ConfigError, match=message):
        C.override(PostureEnvConfig(), assignment)


def test_json_roundtrip(tmp_path):
    cfg = C.apply_overrides(PostureEnvConfig(), ["reward.scales.drift=-3.0", "target.platform_levels=[0.1, 0.2]"])
    path = tmp_path / "config.json"
    C.save_json(cfg, path)
    back = C.load_json(PostureEnvConfig, path)
    assert back == cfg
    blob = path.read_text().replace('"episode_length"', '"episode_lenght"')
    path.write_text(blob)
    with pytest.raises(C.ConfigError, match="episode_lenght"):
        C.load_json(PostureEnvConfig, path)


def test_every_field_is_documented():
    def walk(cls):
        docs = C.field_docs(cls)
        for f in dataclasses.fields(cls):
            assert docs.get(f.name), f"{cls.__name__}.{f.name} has no docstring"
            if dataclasses.is_dataclass(f.type if isinstance(f.type, type) else None):
                walk(f.type)
        for f in dataclasses.fields(cls):
            v = getattr(cls(), f.name)
            if dataclasses.is_dataclass(v):
                walk(type(v))
    walk(PostureEnvConfig)
    lines = C.describe(PostureEnvConfig())
    assert any(l.startswith("reward.scales.reach = ") and "#" in l for l in lines)
