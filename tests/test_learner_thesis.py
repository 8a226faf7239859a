"""With every learner option off the brain is today's, bit for bit (issue 12).

The golden file was written by tests/learner_golden.py from the brain before the options existed.
"""
from __future__ import annotations

import numpy as np
import pytest

from brain import Agent, AgentConfig
from brain.learner import PRESETS
from tests.learner_golden import GOLDEN, GOLDEN_OPTIONS, SCENARIOS, produce, produce_options, run


@pytest.fixture(scope="module")
def golden() -> dict[str, np.ndarray]:
    with np.load(GOLDEN) as d:
        return {k: d[k] for k in d.files}


def test_thesis_learner_reproduces_the_unmodified_brain(golden):
    now = produce()
    assert sorted(now) == sorted(golden)  # no option array appears in a thesis checkpoint
    for key in golden:
        assert np.array_equal(now[key], golden[key]), key


def test_the_thesis_preset_is_the_same_run(golden):
    now = produce(**PRESETS["thesis"])
    for key in golden:
        assert np.array_equal(now[key], golden[key]), key


@pytest.mark.parametrize("option", [dict(decay_start=True), dict(sa_mass=True), dict(edge_postures=True),
                                    dict(ts_init="per_neighbour"), dict(fail_value="stay"), dict(chooser="conn"),
                                    dict(train_x="goal")])
def test_each_option_changes_the_run(golden, option):
    """The golden scenario is sensitive: every option moves it away from the thesis."""
    agent = Agent(AgentConfig(**{**SCENARIOS["ac"], **option}))  # type: ignore[arg-type]
    now = run(agent)
    assert not np.array_equal(now["postures"], golden["ac/postures"])


def test_every_learner_option_reproduces_its_pinned_run():
    """The options' runs are pinned too (tests/data/learner_golden_options.npz), so speed work
    on the shared code (value iteration, the step) cannot change what an option learns."""
    now = produce_options()
    with np.load(GOLDEN_OPTIONS) as d:
        assert sorted(d.files) == sorted(now)
        for key in d.files:
            assert np.array_equal(now[key], d[key]), key


def test_the_extended_preset_learns_as_the_thesis_and_differs_only_in_its_go_to(golden):
    """extended is the thesis's learning with G1 + G3 in go-to (learner-confirm-30) and G6's record
    of landings and go-to over them (learner-goto-landings): every learning step is the golden
    thesis run's, bit for bit, until the scenario's go-to starts; the checkpoint adds the record."""
    from tests.learner_golden import GOTO_AT, STEPS

    for name in ("ac", "sph"):
        now = run(Agent(AgentConfig(**{**SCENARIOS[name], **PRESETS["extended"]})))  # type: ignore[arg-type]
        for key in ("states", "goals", "postures"):
            assert np.array_equal(now[key][:GOTO_AT], golden[f"{name}/{key}"][:GOTO_AT]), (name, key)
        # with no go-to in the run, the whole run and its checkpoint arrays are the thesis's
        plain = run(Agent(AgentConfig(**{**SCENARIOS[name], **PRESETS["extended"]})), goto_at=STEPS)  # type: ignore[arg-type]
        thesis = run(Agent(AgentConfig(**{**SCENARIOS[name], **PRESETS["thesis"]})), goto_at=STEPS)  # type: ignore[arg-type]
        # G6's record of where the moves went, and the posture the pending attempt sent (kept for it)
        assert sorted(k for k in plain if not k.startswith("ckpt.land.") and k != "ckpt.pending_x") == sorted(thesis)
        assert len(plain["ckpt.land.pairs"]) > 0 and np.array_equal(plain["ckpt.pending_x"], plain["postures"][-1])
        for key in thesis:
            assert np.array_equal(plain[key], thesis[key]), (name, key)
    # and the go-to is another: G1 widens a failed attempt's retry, G3 plans again
    now = run(Agent(AgentConfig(**{**SCENARIOS["ac"], **PRESETS["extended"]})))  # type: ignore[arg-type]
    assert not np.array_equal(now["postures"][GOTO_AT:], golden["ac/postures"][GOTO_AT:])
