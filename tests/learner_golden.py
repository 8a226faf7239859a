"""A seeded brain-only run whose output pins the thesis learner bit for bit.

``python -m tests.learner_golden`` wrote tests/data/learner_golden_thesis.npz from the brain as it
was before the learner options existed (commit ff7624a); tests/test_learner_thesis.py reruns the
same scenario and compares every state, posture and checkpoint array exactly.
The "world" is a fixed random map from posture to tilt, so no simulator is needed.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from brain import Agent, AgentConfig

GOLDEN = Path(__file__).resolve().parent / "data" / "learner_golden_thesis.npz"
SCENARIOS = {
    "ac": dict(grid="5x5", chooser="ac"),
    "full": dict(grid="5x5", chooser="acw0", transition_model="full", seed=3),
    "sph": dict(grid="13x3s", chooser="ra", seed=5),
    "ngb": dict(grid="7x7", ra=2, generalize=False, seed=7),
}
STEPS = 240
GOTO_AT = 180


def world(x: np.ndarray, w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A tilt in the unit disk from a posture: a fixed projection, squashed, plus sensor noise."""
    t = np.tanh(w @ x) * 0.95 + rng.normal(0.0, 0.05, 2)
    r = np.hypot(*t)
    return t / r * 0.99 if r >= 1.0 else t


def run(agent: Agent, steps: int = STEPS, goto_at: int = GOTO_AT) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1234)
    w = rng.normal(0.0, 0.7, (2, agent.config.dim_x))
    x = np.zeros(agent.config.dim_x)
    states, goals, postures, modes = [], [], [], []
    for it in range(steps):
        if it == goto_at:
            agent.start_goto(int(np.argmax(agent.som.m)), max_steps=10)
        g = agent.space.global_from_sensors(world(x, w, rng))
        res = agent.step(x, g)
        states.append(res.state)
        goals.append(res.next_goal)
        postures.append(res.x_target)
        modes.append(res.mode == "goto")
        x = np.clip(res.x_target + rng.normal(0.0, 0.02, agent.config.dim_x), -1, 1)
    _, arrays = agent.to_state()
    out = {"states": np.array(states), "goals": np.array(goals), "postures": np.array(postures),
           "modes": np.array(modes)}
    out.update({f"ckpt.{k}": np.asarray(v) for k, v in arrays.items()})
    return out


def produce(**extra: object) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for name, kw in SCENARIOS.items():
        agent = Agent(AgentConfig(**{**kw, **extra}))  # type: ignore[arg-type]
        out.update({f"{name}/{k}": v for k, v in run(agent).items()})
    return out


# The learner options are pinned too, so that a change made for speed cannot move them either.
# ``python -m tests.learner_golden options`` wrote this file from the brain of commit d9dd98e,
# before value iteration was rewritten in place (bench brain, issue 12).
GOLDEN_OPTIONS = GOLDEN.with_name("learner_golden_options.npz")
OPTION_SCENARIOS = ("ac", "sph")
PINNED = ("states", "goals", "postures", "modes", "ckpt.planner.v", "ckpt.planner.q", "ckpt.som.m")


def option_sets() -> dict[str, dict[str, object]]:
    from brain.learner import PRESETS
    from lab.bench import ALL_OPTIONS

    # The file predates L11 (rehearsal), L13, L14 and L15, which bench's set now has too; their own
    # tests pin them.
    later = ("rehearse_every", "rehearse_for", "node_x", "edge_x", "edge_hindsight")
    before_l11 = {k: v for k, v in ALL_OPTIONS.items() if k not in later}
    # "l5" is the extended preset the file was written with (L5's chooser; extended until 2026-12-17)
    return {"all-options": before_l11, "l5": {**PRESETS["thesis"], "chooser": "mass"},
            "stay": dict(fail_value="stay"), "full": dict(transition_model="full")}


def produce_options() -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for opt_name, opts in option_sets().items():
        for name in OPTION_SCENARIOS:
            agent = Agent(AgentConfig(**{**SCENARIOS[name], **opts}))  # type: ignore[arg-type]
            res = run(agent)
            out.update({f"{opt_name}/{name}/{k}": res[k] for k in PINNED})
    return out


if __name__ == "__main__":
    import sys

    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    if sys.argv[1:] == ["options"]:
        np.savez_compressed(GOLDEN_OPTIONS, **produce_options())
        print(f"wrote {GOLDEN_OPTIONS}")
    else:
        np.savez_compressed(GOLDEN, **produce())
        print(f"wrote {GOLDEN}")
