"""The learner flags of ``curiosom train`` and ``curiosom run``, defined once.

``--learner thesis|extended`` picks a preset (brain.learner); the per-option flags override it.
``learner_options(args)`` gives the AgentConfig fields the flags ask for.
"""
from __future__ import annotations

import argparse
import math
from typing import Any

from brain.agent import EDGE_USES, EDGE_XS, LANDING_ROUTES, STABLE_WEIGHT, TRAIN_ONS, TRAIN_XS
from brain.hypersom import NODE_XS
from brain.learner import EXTENSION_CHOOSERS, PRESETS, THESIS, reconcile
from brain.planner import CHOOSERS, FAIL_VALUES, TS_INITS
from server.cli import CliError

DEFAULT_LEARNER = "extended"  # what `curiosom run` and `curiosom train` use without --learner
_FLAGS = tuple(THESIS)  # one flag per learner option (brain.learner.THESIS names them all)


def _threshold(text: str) -> float:
    try:
        v = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from exc
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from exc
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def _positive(text: str) -> float:
    v = _threshold(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def add_learner_arguments(p: argparse.ArgumentParser, chooser: bool = False) -> None:
    """The learner flags; ``chooser`` adds --chooser too (train has its own)."""
    g = p.add_argument_group("learner (docs/algorithm.md, \"Learner options\")")
    g.add_argument("--learner", choices=sorted(PRESETS), default=None,
                   help=f"preset: the thesis's learner or the extended one (default {DEFAULT_LEARNER})")
    if chooser:
        g.add_argument("--chooser", choices=list(CHOOSERS), default=None, help="action chooser (default ac)")
    g.add_argument("--edge-postures", action="store_true", default=None,
                   help="L1: a posture per state-action, two-step execution")
    g.add_argument("--edge-threshold", type=_threshold, default=None, metavar="M",
                   help="L1: edge mass before its posture is used (default 1.0)")
    g.add_argument("--edge-use", choices=list(EDGE_USES), default=None,
                   help="L1: where edge postures are used: 'both' (default), 'goto' (learning stays the "
                        "thesis's) or 'record' (kept for --goto-replay only: learning and go-to stay as without them)")
    g.add_argument("--edge-x", choices=list(EDGE_XS), default=None,
                   help="L14: an edge holds the mass-weighted mean of its arrivals' postures ('mean', default) "
                        "or the last posture sent that made its move ('sent'); needs --edge-postures")
    g.add_argument("--edge-hindsight", action="store_true", default=None,
                   help="L15: a learning move that arrived in another state than its goal trains that "
                        "state's edge too, as a success with its posture; needs --edge-postures")
    g.add_argument("--sa-mass", action="store_true", default=None, help="L2: per-state-action mass")
    g.add_argument("--decay-start", action="store_true", default=None,
                   help="L3: a failure decays the start node too")
    g.add_argument("--ts-init", choices=list(TS_INITS), default=None, help="L6: T(s_g) initiation")
    g.add_argument("--fail-value", choices=list(FAIL_VALUES), default=None,
                   help="L6: 'stay' keeps gamma V(s_i) for a failure in Q")
    g.add_argument("--train-x", choices=list(TRAIN_XS), default=None,
                   help="L8: the hyperSOM learns the posture read after the rest ('present', the thesis) "
                        "or the one sent ('goal')")
    g.add_argument("--train-on", choices=list(TRAIN_ONS), default=None,
                   help="L12: the hyperSOM trains on every move ('all', the thesis) or only on moves that "
                        "arrived from another state ('arrivals')")
    g.add_argument("--node-x", choices=list(NODE_XS), default=None,
                   help="L13: a node takes its datapoint as the mass-weighted mean ('mean', eq 2.17, the thesis) "
                        "or as the posture itself ('last')")
    g.add_argument("--freeze-every", type=_count, default=None, metavar="N",
                   help="L9: a period of N learning steps whose last --freeze-for steps leave the hyperSOM "
                        "frozen while the planner learns (default 0, off)")
    g.add_argument("--freeze-for", type=_count, default=None, metavar="N",
                   help="L9: frozen steps at the end of each --freeze-every period (1..N-1)")
    g.add_argument("--radius-scale", type=_positive, default=None, metavar="C",
                   help="L10: GetTarget's search radius C / (1 + m), capped at 1 (default 1.0, eq 2.14)")
    g.add_argument("--rehearse-every", type=_count, default=None, metavar="N",
                   help="L11: a period of N learning steps whose last --rehearse-for attempts head for a "
                        "visited state drawn at random, as a go-to does, with learning on (default 0, off)")
    g.add_argument("--rehearse-for", type=_count, default=None, metavar="N",
                   help="L11: rehearsal attempts at the end of each --rehearse-every period (1..N-1)")
    g.add_argument("--goto-widen", action="store_true", default=None,
                   help="G1: a failed go-to attempt doubles the search radius of its retry")
    g.add_argument("--goto-retry", action="store_true", default=None,
                   help="G2: go-to plans a failed attempt as a retry from where it started (learning unchanged)")
    g.add_argument("--goto-adapt", action="store_true", default=None,
                   help="G3: a go-to counts its own attempts in its copy of P_SA and plans again after each "
                        "(learning unchanged)")
    g.add_argument("--record-outcomes", action="store_true", default=None,
                   help="G4's record: the brain also keeps where each failed attempt led (the full model's "
                        "T(s_i, s_g, s_f)) without learning from it")
    g.add_argument("--goto-full", action="store_true", default=None,
                   help="G4: a go-to values where failed attempts led, from that record (needs --record-outcomes; "
                        "not with G2 or G3, so with --learner thesis)")
    g.add_argument("--record-landings", action="store_true", default=None,
                   help="G6's record: learning also keeps, per pair of states one move joined, how often and "
                        "the last posture sent that did it (nothing reads it while learning)")
    g.add_argument("--goto-landings", action="store_true", default=None,
                   help="G6: a go-to follows the fewest recorded hops to its target, sending each hop's "
                        "posture, and drops a hop that fails (needs --record-landings)")
    g.add_argument("--goto-settle", action="store_true", default=None,
                   help="G7: a go-to move that lands in the target is followed by one move to the target's "
                        "node posture itself; the go-to ends once that leaves the body in the target")
    g.add_argument("--landing-keep", type=_count, default=None, metavar="K",
                   help="G9: G6's record keeps per pair the last K postures sent that joined it, each with the "
                        "posture held when it was sent; a go-to hop sends the one sent from nearest where the "
                        "body is (default 1, G6 alone; needs --record-landings)")
    g.add_argument("--goto-landings-route", choices=LANDING_ROUTES, default=None,
                   help="G8 / G10: which recorded route G6 follows: the fewest hops (default), the one whose "
                        "hops are likeliest to succeed in turn, a hop recorded c times as c / (c + 2) "
                        "(likely), or the one through states the hyperSOM knows, a hop into a state of mass m "
                        f"on the way costing 1 + {STABLE_WEIGHT:g} / (1 + m) (stable) (needs --goto-landings)")
    g.add_argument("--goto-settle-once", action="store_true", default=None,
                   help="G7b: a G7 settle that leaves the target is not made again in that go-to "
                        "(needs --goto-settle)")
    g.add_argument("--goto-replay", action="store_true", default=None,
                   help="G5: a go-to attempt whose edge holds the posture sent that last made that move sends "
                        "it itself, until it fails in that go-to (needs --edge-postures --edge-x sent)")
    g.add_argument("--goto-adapt-weight", type=_positive, default=None, metavar="K",
                   help="G3w: one of the go-to's own outcomes counts as K learned ones in G3's plan "
                        "(default 1; needs --goto-adapt)")


# The thesis's numeric parameters (section 3.2.1; the defaults are Experiment 1's values, which the
# thesis "chose because they work", not tuned): flags for parameter studies. They are not learner
# options, so they leave the learner's name alone: with other values it is still the thesis's
# algorithm (or the preset's), and the values are in config.json and the checkpoint's config.
PARAMETERS: dict[str, tuple[str, str]] = {
    "gamma": ("--gamma", "discount of future reward, eq 2.1 (thesis 0.9)"),
    "lam": ("--lam", "mass decay of a failed goal, eq 2.18 (thesis 0.8)"),
    "max_ts": ("--max-ts", "cap of the transitions recorded per goal state, eq 2.9 (thesis 200)"),
    "max_tsa": ("--max-tsa", "cap of the transitions recorded per state-action, eq 2.9 (thesis 20)"),
    "xi": ("--xi", "generalisation decay of eq 2.26: a neighbour k grid steps away gets e^(-xi k) of a "
                   "datapoint's mass (thesis ln 100 = 4.605)"),
}


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from exc
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return v


def add_parameter_arguments(p: argparse.ArgumentParser) -> None:
    """``--gamma``, ``--lam``, ``--max-ts``, ``--max-tsa``, ``--xi``: the thesis's parameters (PARAMETERS);
    their ranges are brain.AgentConfig's, whose message names the parameter."""
    g = p.add_argument_group("thesis parameters (section 3.2.1; docs/algorithm.md, \"Parameters\")")
    for name, (flag, text) in PARAMETERS.items():
        g.add_argument(flag, dest=name, type=_finite, default=None, metavar="V", help=text)


def parameter_options(args: argparse.Namespace) -> dict[str, float]:
    """The AgentConfig fields the parameter flags that were given ask for."""
    return {k: getattr(args, k) for k in PARAMETERS if getattr(args, k, None) is not None}


def add_tilt_axes_argument(p: argparse.ArgumentParser) -> None:
    """``--tilt-axes 2|3`` of train and run: a sensor option of the simulated body, not a learner
    option (L7 up/down sight, docs/algorithm.md); None when not given (2, the thesis)."""
    p.add_argument("--tilt-axes", type=int, choices=[2, 3], default=None,
                   help="accelerometer axes of the simulated body: 2 (thesis, default) or 3 for "
                        "up/down sight, which needs a full-sphere grid such as 13x6S")


def explicit_options(args: argparse.Namespace) -> dict[str, Any]:
    """Only the per-option flags that were given (the chooser is the command's own flag)."""
    return {k: getattr(args, k) for k in _FLAGS if getattr(args, k, None) is not None}


def learner_options(args: argparse.Namespace, default: bool = True, model: str | None = None) -> dict[str, Any]:
    """AgentConfig fields: the preset (given, or the default one), then the explicit flags.

    A preset may name its chooser; ``--chooser`` wins over it. The default preset (``extended``,
    whose go-to G3 plans on the success model) gives way to ``thesis`` under ``model`` "full",
    the full transition model; ``--learner extended`` with it is refused by AgentConfig."""
    name = args.learner or (DEFAULT_LEARNER if default and model != "full" else None)  # None: thesis
    base = dict(PRESETS[name]) if name is not None and (args.learner or name != "thesis") else {}
    out = {**base, **explicit_options(args)}
    if getattr(args, "chooser", None) is not None:
        out["chooser"] = args.chooser
    return out


def asked(args: argparse.Namespace) -> bool:
    """Whether the command line named a learner or any learner option."""
    return args.learner is not None or bool(explicit_options(args))


def continue_config(cfg_d: dict[str, Any], args: argparse.Namespace) -> dict[str, Any]:
    """A checkpoint's agent config, reconciled with the learner the command line asks for."""
    if not asked(args):
        return cfg_d
    from brain import AgentConfig

    try:
        ckpt = AgentConfig.from_dict(cfg_d)
        base = {**cfg_d, **THESIS}
        if args.learner is not None and base.get("chooser") in EXTENSION_CHOOSERS:
            base["chooser"] = "ac"  # a named preset brings its own chooser, or the thesis's AC
        want = AgentConfig.from_dict({**base, **learner_options(args)})
        return reconcile(ckpt, want).to_dict()
    except ValueError as exc:
        raise CliError(str(exc)) from exc


def with_learner(settings: Any, args: argparse.Namespace) -> Any:
    """Daemon settings with the learner and parameter flags merged into ``[agent]`` (flags win,
    then [agent])."""
    model = settings.agent.get("transition_model")
    default = {} if args.learner else learner_options(args, default=True, model=model)
    # the named preset, the option flags, --chooser, and the parameter flags
    given = {**learner_options(args, default=False), **parameter_options(args)}
    if given:  # flags that are wrong by themselves are named as flags, not as the [agent] table
        from brain import AgentConfig

        try:
            AgentConfig(dim_x=1, **{**default, **given})
        except (TypeError, ValueError) as exc:
            raise CliError(f"learner flags: {exc}") from exc
    agent = {**default, **settings.agent, **given}
    return settings.model_copy(update={"agent": agent})
