"""The effect interface: every registered effect is complete and consistent."""

import dataclasses

import pytest

from stainbake.budget import PARTICLE_BYTES, estimate_memory
from stainbake.config import load_preset
from stainbake.effects import REGISTRY, STAGES, in_stage, parse_effects
from stainbake.effects.base import HOOKS


@pytest.mark.parametrize("name", list(REGISTRY))
def test_effect_declares_what_the_pipeline_needs(name):
    effect = REGISTRY[name]
    assert effect.name == name and effect.stage in STAGES
    assert all(r in REGISTRY for r in effect.requires)
    for f in dataclasses.fields(effect.Params):
        assert f.metadata.get("doc"), f"{name}.{f.name} has no doc"
    pieces = effect.kernel_pieces(frozenset(REGISTRY))
    assert set(pieces) <= set(HOOKS), set(pieces) - set(HOOKS)
    if pieces:
        assert effect.stage == "simulate", "only simulate-stage effects have kernel hooks"
    if effect.State is None:
        assert not pieces, "hooks need state to read"
    assert set(effect.map_names()) <= set(effect.channel_names)


def test_effects_enter_only_their_own_stage():
    effects = parse_effects({"adhesion": {}, "moss": {}}, "effects")
    assert set(in_stage(effects, "simulate")) == {"rain", "adhesion"}
    assert set(in_stage(effects, "accumulate")) == {"moss"}
    assert in_stage(effects, "resample") == {}
    with pytest.raises(ValueError, match="unknown stage"):
        in_stage(effects, "export")


def test_memory_estimate_counts_only_enabled_effects():
    preset = load_preset("draft")
    n = preset.simulate.max_particles

    def particles(effects):
        return next(p.device_bytes for p in estimate_memory(preset, effects) if p.setting.startswith("simulate"))

    rain_only = particles(parse_effects({}, "effects"))
    dirty = particles(parse_effects({"insoluble_dirt": {}, "soluble_dirt": {}}, "effects"))
    assert dirty - rain_only == n * (REGISTRY["insoluble_dirt"].particle_bytes
                                     + REGISTRY["soluble_dirt"].particle_bytes)
    assert particles(None) >= dirty and rain_only >= n * PARTICLE_BYTES
