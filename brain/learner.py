"""Learner presets: the thesis's learner and the extended one (docs/algorithm.md, "Learner options").

A learner is a set of AgentConfig option values. ``thesis`` is every option at the value that
reproduces the thesis bit for bit; ``extended`` is the combination confirmed in
docs/experiments/learner-confirm-30/ (the thesis's learning, G1 + G3 in go-to). A config with
any other option values is ``custom``.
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
    "record_outcomes": False,
    "goto_widen": False, "goto_retry": False, "goto_adapt": False, "goto_adapt_weight": 1.0, "goto_full": False,
    "goto_replay": False, "record_landings": False, "goto_landings": False, "goto_settle": False,
    "goto_settle_once": False, "goto_landings_route": "hops", "landing_keep": 1,
}
EXTENSION_CHOOSERS = ("mass", "conn")
# Records that nothing in learning reads (G6's landings): a checkpoint converts to one, starting
# it empty, or from one, dropping it, as for the go-to options.
RECORD_OPTIONS = ("record_landings", "landing_keep")  # G9's kept postures are G6's record too
GOTO_OPTIONS = ("goto_widen", "goto_retry", "goto_adapt", "goto_adapt_weight", "goto_full",
                "goto_replay", "goto_landings", "goto_settle", "goto_settle_once", "goto_landings_route")  # G1-G8: a go-to only
# The thesis's learning with G1 + G3 in go-to: a failed attempt widens its retry's radius, and
# the go-to counts its own attempts and plans again after each. Chosen on seeds 0-9
# (docs/experiments/learner-goto-adapt: 0.46 against 0.39, p = 0.008), not confirmed on ten
# seeds 100-109 (0.54 against 0.52, p = 0.41), then confirmed by a rule written before its
# cells ran on 30 seeds no run had used (docs/experiments/learner-confirm-30, seeds 300-329:
# 0.523 against 0.493, p < 0.001, 22 seeds up, 6 down). Learning, the hyperSOM and the planner
# are the thesis's bit for bit; only a go-to differs. Until 2026-12-17 `extended` was L5 (the
# mass-change chooser), which did not confirm (learner-confirm: 0.463 against 0.515, p = 0.38).
#
# Since 2026-12-18 also G6: learning records, per pair of states one move joined, the last posture
# sent that did it (record_landings, read by nothing in learning), and a go-to follows the fewest
# recorded hops to its target (goto_landings). Chosen on seeds 0-9 and confirmed on 100-109 by
# rules written before their cells ran (docs/experiments/learner-goto-landings: paired on the
# same brains against G1 + G3, 0.73 against 0.46, p = 0.004, and 0.72 against 0.54, p = 0.010).
# Learning is still the thesis's bit for bit.
EXTENDED: dict[str, Any] = {**THESIS, "goto_widen": True, "goto_adapt": True,
                            "record_landings": True, "goto_landings": True}
EXTENDED_CHOOSER: str | None = None  # the chooser is the run's own (AC by default), as for thesis
# A preset is AgentConfig fields. Neither names a chooser now: Experiment 2's AC, AC_w=0 and RA
# are all the thesis's learner, or all the extended one. A preset may name one (the L5
# extended did; --chooser still overrides it).
PRESETS: dict[str, dict[str, Any]] = {
    "thesis": THESIS,
    "extended": {**EXTENDED, **({"chooser": EXTENDED_CHOOSER} if EXTENDED_CHOOSER else {})},
}


def options_of(cfg: AgentConfig) -> dict[str, Any]:
    return {k: getattr(cfg, k) for k in THESIS}


def differences(cfg: dict[str, Any], preset: str = "thesis") -> dict[str, Any]:
    """The learning fields of an agent config (as ``AgentConfig.to_dict()`` gives it) that differ
    from a preset (the thesis's learner by default) with Experiment 1's parameters: what a
    ``custom`` learner changed, or what a run changed on top of its preset."""
    from brain.agent import AgentConfig

    base = {**AgentConfig().to_dict(), **PRESETS[preset]}
    keys = [*THESIS, "chooser", "transition_model", "generalize", "gamma", "lam", "max_ts", "max_tsa", "xi"]
    return {k: cfg[k] for k in keys if k in cfg and cfg[k] != base.get(k)}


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

    The same learner options: the checkpoint's config. Options that differ only in the go-to
    (GOTO_OPTIONS) convert either way, since a go-to's state is its own. A thesis checkpoint
    asked to continue as another learner is converted (every option's state starts empty, see
    ``Agent.from_state``). Any other mismatch is refused with one line (LearnerMismatchError).
    """
    a, b = options_of(ckpt), options_of(want)
    same_chooser = ckpt.chooser == want.chooser or (ckpt.chooser not in EXTENSION_CHOOSERS
                                                    and want.chooser not in EXTENSION_CHOOSERS)
    if a == b and same_chooser:
        return ckpt
    free = (*GOTO_OPTIONS, *RECORD_OPTIONS)
    if same_chooser and all(a[k] == b[k] for k in a if k not in free):
        # Only the go-to differs (a go-to keeps nothing in the brain between go-tos), or a record
        # that learning never reads: every learner converts to every other (thesis <-> extended,
        # say, or the extended learner of before G6 to today's, with an empty record).
        return dataclasses.replace(ckpt, **{k: b[k] for k in free})
    if ckpt.learner == "thesis" and ckpt.transition_model == want.transition_model:
        return dataclasses.replace(ckpt, **b, chooser=want.chooser if not same_chooser else ckpt.chooser)
    diff = sorted(k for k in a if a[k] != b[k]) + ([] if same_chooser else ["chooser"])
    raise LearnerMismatchError(f"checkpoint was made by the {ckpt.learner} learner, this run uses the {want.learner} "
                               f"learner (differs in {', '.join(diff)}); only thesis -> another learner converts, "
                               f"or a change of the go-to options and records alone ({', '.join((*GOTO_OPTIONS, *RECORD_OPTIONS))})")
