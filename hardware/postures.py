"""Named tilts of the Bioloid at rest, (x, y) in g, as measured on the simulated body.

Used to turn a named go-to target ("back", "belly", ...) into a state, and by evaluation.

``NAMED_UP`` is the same for a 3-axis sensor (up/down sight, docs/algorithm.md L7): the world's
up in the sensor frame (x to the robot's left, y backwards, z towards the head), so sitting
(chest upright, head up) and standing on the head (head down) differ in z while their 2-axis
readings are the same. Measured on the simulated body as (x, y) were; "head" is sitting's (x, y)
with the head down, the posture a 2-axis sensor takes for sitting (thesis section 6.1.2).
"""
NAMED_TILTS: dict[str, tuple[float, float]] = {
    "back": (0.0, -1.0),
    "belly": (0.0, 1.0),
    "left": (-0.98, 0.2),
    "right": (0.98, 0.2),
    "sitting": (0.0, -0.14),
}

NAMED_UP: dict[str, tuple[float, float, float]] = {
    "back": (0.0, -1.0, 0.0),
    "belly": (0.0, 1.0, 0.0),
    "left": (-0.98, 0.2, 0.0),
    "right": (0.98, 0.2, 0.0),
    "sitting": (0.0, -0.14, 0.99),
    "head": (0.0, -0.14, -0.99),
}


def named_reading(name: str, axes: int = 2) -> tuple[float, ...]:
    """The resting reading of a named posture for a sensor of ``axes`` axes (KeyError if none)."""
    return NAMED_UP[name] if axes == 3 else NAMED_TILTS[name]


def posture_names(axes: int = 2) -> list[str]:
    """The named postures a state space over ``axes`` tilt axes can aim at (3: also "head")."""
    return list(NAMED_UP if axes == 3 else NAMED_TILTS)


# The go-to tests of thesis section 5.3.3 as routes between named postures, each leg one go-to:
# lab/evaluate runs them on the body, the daemon's /api/skills says what the brain believes of them.
PAIRS = ("right", "left", "belly")  # back <-> X, tested both ways
ROLLS = {"cw": ("right", "belly", "left", "back"), "ccw": ("left", "belly", "right", "back")}


def thesis_routes() -> dict[str, tuple[str, ...]]:
    """Each test's name (as lab/evaluate names its directions) and the postures it passes, from
    the first: "back->right": ("back", "right"), ..., "roll cw": ("back", "right", "belly",
    "left", "back"), ..., "back->sitting"."""
    routes: dict[str, tuple[str, ...]] = {}
    for t in PAIRS:
        routes[f"back->{t}"] = ("back", t)
        routes[f"{t}->back"] = (t, "back")
    for name, legs in ROLLS.items():
        routes[f"roll {name}"] = ("back", *legs)
    routes["back->sitting"] = ("back", "sitting")
    return routes
