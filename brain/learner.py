"""Learner presets: the thesis's learner and the extended one (docs/algorithm.md, "Learner options").

A learner is a set of AgentConfig option values. ``thesis`` is every option at the value that
reproduces the thesis bit for bit; ``extended`` is the combination chosen by the ablation in
docs/experiments/learner-ablation/. A config with any other option values is ``custom``.
"""
from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from brain.agent import AgentConfig

# The options and their thesis values. chooser and transition_model are shared with the
# thesis's own experiments (Experiment 2 varies the chooser), so only their extensions count.
THESIS: dict[str, Any] = {
    "edge_postures": False, "edge_threshold": 1.0, "edge_use": "both", "edge_x": "mean", "edge_hindsight": False, "sa_mass": False, "decay_start": False,
    "ts_init": "once", "fail_value": "none", "train_x": "present", "train_on": "all", "node_x": "mean", "freeze_every": 0, "freeze_for": 0,
    "radius_scale": 1.0, "rehearse_every": 0, "rehearse_for": 0,
    "goto_widen": False, "goto_retry": False, "goto_adapt": False,
}
EXTENSION_CHOOSERS = ("mass", "conn")
# Chosen on seeds 0-9 (docs/experiments/learner-ablation, learner-combo) by a rule fixed
# before the combinations were read: the best mean go-to, a combination only if it beats the
# best single option by 0.02. L5 (the mass-change chooser) alone; L5 + L6b tied it (0.570
# both), the other combinations were lower. Not confirmed on seeds 100-109 (learner-confirm:
# 0.463 against the thesis's 0.515, p = 0.38), so it is not the default (server/learner_flags).
EXTENDED: dict[str, Any] = dict(THESIS)
EXTENDED_CHOOSER: str | None = "mass"  # None would leave the chooser out of the preset
# A preset is AgentConfig fields. thesis names no chooser: Experiment 2's AC, AC_w=0 and RA
# are all the thesis's learner. extended names its own (--chooser still overrides it).
PRESETS: dict[str, dict[str, Any]] = {
    "thesis": THESIS,
    "extended": {**EXTENDED, **({"chooser": EXTENDED_CHOOSER} if EXTENDED_CHOOSER else {})},
}


def options_of(cfg: AgentConfig) -> dict[str, Any]:
    return {k: getattr(cfg, k) for k in THESIS}


def differences(cfg: dict[str, Any]) -> dict[str, Any]:
    """The learning fields of an agent config (as ``AgentConfig.to_dict()`` gives it) that differ
    from the thesis's learner with Experiment 1's parameters: what a ``custom`` learner changed."""
    from brain.agent import AgentConfig

    base = AgentConfig()
    keys = [*THESIS, "chooser", "transition_model", "generalize", "gamma", "lam", "max_ts", "max_tsa", "xi"]
    return {k: cfg[k] for k in keys if k in cfg and cfg[k] != getattr(base, k)}


def learner_name(cfg: AgentConfig) -> str:
    opts = options_of(cfg)
    if opts == THESIS and cfg.chooser not in EXTENSION_CHOOSERS and cfg.transition_model == "success":
        return "thesis"
    chooser_ok = EXTENDED_CHOOSER is None and cfg.chooser not in EXTENSION_CHOOSERS or cfg.chooser == EXTENDED_CHOOSER
    if opts == EXTENDED and chooser_ok and cfg.transition_model == "success":
        return "extended"
    return "custom"


class LearnerMismatchError(ValueError):
    """A checkpoint of one learner asked to continue as another, where no conversion is defined.

    The checkpoint itself is whole, so a caller must not treat it as damaged.
    """


def reconcile(ckpt: AgentConfig, want: AgentConfig) -> AgentConfig:
    """The config to continue a checkpoint with when a run asks for the learner ``want``.

    The same learner options: the checkpoint's config. A thesis checkpoint asked to continue
    as another learner is converted (every option's state starts empty, see
    ``Agent.from_state``). Any other mismatch is refused with one line (LearnerMismatchError).
    """
    a, b = options_of(ckpt), options_of(want)
    same_chooser = ckpt.chooser == want.chooser or (ckpt.chooser not in EXTENSION_CHOOSERS
                                                    and want.chooser not in EXTENSION_CHOOSERS)
    if a == b and same_chooser:
        return ckpt
    if ckpt.learner == "thesis" and ckpt.transition_model == want.transition_model:
        return dataclasses.replace(ckpt, **b, chooser=want.chooser if not same_chooser else ckpt.chooser)
    diff = sorted(k for k in a if a[k] != b[k]) + ([] if same_chooser else ["chooser"])
    raise LearnerMismatchError(f"checkpoint was made by the {ckpt.learner} learner, this run uses the {want.learner} "
                     f"learner (differs in {', '.join(diff)}); only thesis -> another learner converts")
