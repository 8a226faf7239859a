"""The learning core: hyperSOM, curiosity planner and state spaces (Loviken 2015).

Pure numpy and the standard library: no I/O, no asyncio, no robot knowledge. It turns the
current direct and global coordinates (x, g) into the next goal state and target posture.
"""
from brain.agent import FORMAT_VERSION, Agent, AgentConfig, StepResult
from brain.hypersom import HyperSOM
from brain.metrics import failure_histogram, failure_probability
from brain.planner import Planner, kl
from brain.states import CartesianGrid, GraphSpace, GridSpec, SphericalGrid, StateSpace, make_space, tilt_axes_problem

__all__ = [
    "FORMAT_VERSION", "Agent", "AgentConfig", "CartesianGrid", "GraphSpace", "GridSpec", "HyperSOM",
    "Planner", "SphericalGrid", "StateSpace", "StepResult", "failure_histogram",
    "failure_probability", "kl", "make_space", "tilt_axes_problem",
]
