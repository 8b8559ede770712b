"""Every stage's agent satisfies the agent interface the trainer and evaluation rely on."""

import pytest
import train_helpers

from telegate_jax.stages import agent as agent_lib
from telegate_jax.stages import baselines, expert, gate


@pytest.mark.parametrize("make", [
    lambda: expert.make_agent(train_helpers.tiny_config()),
    lambda: gate.GateAgent(4, expert.make_agent(train_helpers.tiny_config()), mode="top1"),
    lambda: gate.GateAgent(4, expert.make_agent(train_helpers.tiny_config()), mode="top2"),
    lambda: gate.GateAgent(4, expert.make_agent(train_helpers.tiny_config()), mode="oracle"),
    lambda: baselines.MoEAgent(4),
    lambda: baselines.DaggerAgent(gate.GateAgent(2, expert.make_agent(train_helpers.tiny_config()),
                                                 mode="oracle")),
], ids=["expert", "gate-top1", "gate-top2", "oracle", "moe", "dagger"])
def test_each_agent_satisfies_the_protocol(make):
    a = make()
    assert isinstance(a, agent_lib.Agent)
    assert a.gated == isinstance(a, gate.GateAgent)
    assert a.num_experts >= 1 and isinstance(a.frozen_keys, tuple)
    assert not a.use_vae or hasattr(a, "predict_future")


def test_the_stage_table_knows_every_stage_once():
    from telegate_jax.stages import runs

    assert sorted(runs.AGENT_FACTORIES) == ["dagger", "expert", "gate", "moe"]
    with pytest.raises(ValueError, match="unknown stage 'nope'"):
        runs.make_agent(train_helpers.tiny_config(stage="nope"))
