"""The brain's file format: the checkpoint that the daemon and the lab both read and write.

A checkpoint is an ``.npz`` of ``agent.to_state()``'s arrays plus a JSON header stored as the
uint8 array ``__header__`` (format version, iteration, grid, robot identity, the last
observation, and the agent's own header). It sits below ``server`` (the daemon's data
directory, ``server.persistence``) and ``lab`` (offline training and evaluation), so neither
reaches into the other for it. Writes are atomic (``atomic_write``).
"""
from __future__ import annotations

import io
import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from hardware.errors import BadConfigError
from hardware.robot import RobotInfo

CHECKPOINT_FORMAT = 1  # bump when the header layout below changes
CHECKPOINT_NAME = "brain.npz"
HEADER_KEY = "__header__"


class CheckpointMismatchError(BadConfigError):
    """A checkpoint of another format version, grid or robot than this run."""


def fsync_dir(path: Path) -> None:
    # The rename is durable only once the directory entry is on disk.
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: Path, data: bytes, mode: int = 0o644, keep_prev: bool = False) -> None:
    """Write ``data`` to ``path`` so that a crash leaves either the old or the new file.

    Temp file in the same directory, fsync, (optionally keep the old file as ``.prev`` via a
    hard link, so ``path`` exists at every instant), rename over, fsync the directory.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if keep_prev and path.exists():
            prev = path.with_name(path.name + ".prev")
            prev_tmp = prev.with_name(f".{prev.name}.{os.getpid()}.tmp")
            prev_tmp.unlink(missing_ok=True)
            os.link(path, prev_tmp)
            os.replace(prev_tmp, prev)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps(obj: Any) -> str:
    """JSON for headers, rows and messages; numpy scalars and arrays become plain numbers."""
    return json.dumps(obj, default=json_default, separators=(",", ":"))


def robot_identity(info: RobotInfo) -> dict[str, Any]:
    """What a checkpoint records of the robot it was learned on (checked on resume)."""
    return {"kind": info.kind, "name": info.name, "dim_x": info.dim_x, "tilt_axes": info.tilt_axes}


def checkpoint_header(agent_header: dict[str, Any], *, iteration: int, grid: str,
                      robot: dict[str, Any], last: dict[str, Any] | None = None) -> dict[str, Any]:
    """The header of a checkpoint file around ``agent.to_state()``'s own header.

    ``robot`` is {kind, name, dim_x, tilt_axes}; ``last`` is {state, g, g3} of the last observation.
    One place for the layout, so the daemon and offline training write the same files.
    """
    return {"format": CHECKPOINT_FORMAT, "iteration": int(iteration), "grid": grid,
            "robot": dict(robot), "saved": time.time(), "last": dict(last or {}),
            "agent": agent_header}


def encode_checkpoint(header: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
    if HEADER_KEY in arrays:
        raise ValueError(f"array name {HEADER_KEY!r} is reserved for the header")
    buf = io.BytesIO()
    head = np.frombuffer(dumps(header).encode(), dtype=np.uint8)
    np.savez(buf, **{HEADER_KEY: head}, **arrays)
    return buf.getvalue()


def read_checkpoint(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Header and arrays of a checkpoint file; BadConfigError if it is not one."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except Exception as exc:  # zipfile/numpy raise many kinds for a damaged file
        raise BadConfigError(f"{path} is not a readable checkpoint: {exc}") from exc
    if HEADER_KEY not in arrays:
        raise BadConfigError(f"{path} has no curiosom header; not a checkpoint of this daemon")
    try:
        header = json.loads(arrays.pop(HEADER_KEY).tobytes().decode())
    except ValueError as exc:
        raise BadConfigError(f"{path}: damaged checkpoint header: {exc}") from exc
    return header, arrays


def axes_of(robot: dict[str, Any]) -> int:
    """The tilt axes a checkpoint's robot identity records (2 before they were recorded)."""
    return int(robot.get("tilt_axes", 2))


def check_compatible(header: dict[str, Any], expected: dict[str, Any], source: Path,
                     check_robot: bool = True) -> None:
    """Refuse a checkpoint that does not fit this run, with a message saying how to proceed."""
    fmt = header.get("format")
    if fmt != CHECKPOINT_FORMAT:
        raise CheckpointMismatchError(
            f"{source}: checkpoint format {fmt!r}, this daemon reads format {CHECKPOINT_FORMAT}")
    if header.get("grid") != expected["grid"]:
        raise CheckpointMismatchError(
            f"{source}: checkpoint is for grid {header.get('grid')!r}, this run uses "
            f"{expected['grid']!r}; pass --grid {header.get('grid')} or --fresh")
    robot, want = header.get("robot", {}), expected["robot"]
    if robot.get("dim_x") != want["dim_x"]:
        raise CheckpointMismatchError(
            f"{source}: checkpoint has {robot.get('dim_x')} servos, robot {want['name']!r} has "
            f"{want['dim_x']}")
    had, has = axes_of(robot), axes_of(want)
    if had != has:
        raise CheckpointMismatchError(
            f"{source}: checkpoint was learned with a {had}-axis tilt sensor, this robot has {has}; "
            f"up/down sight needs a brain of its own (--fresh)")
    if check_robot and (robot.get("kind"), robot.get("name")) != (want["kind"], want["name"]):
        raise CheckpointMismatchError(
            f"{source}: checkpoint was learned on robot {robot.get('kind')}/{robot.get('name')}, "
            f"this run drives {want['kind']}/{want['name']}; use --robot {robot.get('kind')}, "
            f"--fresh, or --brain FILE to start deliberately from another robot's brain")
