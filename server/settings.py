"""Process settings of the daemon: one validated, frozen object passed into everything.

Sources, lowest priority first: built-in defaults, the TOML file given with ``--config``, the
``CURIOSOM_TOKEN`` environment variable, then command-line flags. The TOML file holds the
settings below at top level, plus optional ``[agent]`` (extra ``brain.AgentConfig`` fields) and
``[robot_options]`` (keyword arguments for the robot backend) tables. A robot description file
(``hardware/configs/*.toml``, recognised by its ``[[servos]]``) may be given as ``--config``
instead: it selects the Dynamixel backend with that description.
"""
from __future__ import annotations

import ipaddress
import os
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from hardware.errors import BadConfigError

RobotKind = Literal["sim", "dynamixel"]
TOKEN_ENV = "CURIOSOM_TOKEN"
MIN_TOKEN_LEN = 16
# The simulator's pace, simulated seconds per real second (--speed, POST /api/speed): below
# 0.01 a one-second move would take minutes of wall time and the loop would look hung.
MIN_SPEED, MAX_SPEED = 0.01, 1000.0


def default_data_dir(env: dict[str, str] | None = None) -> Path:
    """systemd's StateDirectory when run as a service, else the XDG data home."""
    env = dict(os.environ) if env is None else env
    if env.get("STATE_DIRECTORY"):
        # systemd may pass several colon-separated directories; ours is the first.
        return Path(env["STATE_DIRECTORY"].split(":")[0])
    base = env.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "curiosom"


def is_loopback(host: str) -> bool:
    """True for addresses only this machine can reach (a name other than localhost is not)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


class Settings(BaseModel):
    """Everything the daemon process needs; learner parameters live in ``agent``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    robot: RobotKind = "sim"  # backend: MuJoCo simulation or the Dynamixel bus
    host: str = "127.0.0.1"  # bind address; non-loopback needs a configured token
    port: int = Field(8000, ge=0, le=65535)  # 0 picks a free port (tests)
    data_dir: Path = Field(default_factory=default_data_dir)
    token: str | None = Field(None, min_length=MIN_TOKEN_LEN)  # None: generated into data_dir
    fast: bool = False  # drop wall-clock pacing of the simulation
    paused: bool = False  # start paused; the learning loop waits for resume
    fresh: bool = False  # archive the current run and start a new brain
    brain: Path | None = None  # start from this pre-trained checkpoint (thesis Experiment 3)
    grid: str = "5x5"  # state grid, "AxB[xC][s]"
    iterations: int | None = Field(None, ge=1)  # stop after this many iterations (tests)
    t_move: float = Field(1.0, gt=0, le=10)  # seconds the servos get to reach x_target (3.2.6 step 9)
    t_rest: float = Field(1.0, ge=0, le=10)  # seconds to settle before a reading (step 11)
    seed: int = 0  # seeds the agent and the simulation
    fault_retries: int = Field(3, ge=0, le=100)  # automatic resumes after a bus fault; 0: wait for a person
    fault_retry_s: float = Field(5.0, gt=0, le=600)  # first wait before one; doubles each time
    live_hz: float = Field(20.0, ge=1, le=100)  # rate of the websocket "live" stream
    ws_queue: int = Field(256, ge=8, le=100_000)  # messages buffered per client before it is dropped
    viser: bool = True  # start the 3D view if server.viser_view is installed
    viser_port: int = Field(8080, ge=0, le=65535)
    allowed_hosts: tuple[str, ...] = ()  # extra host names a browser may use to reach us
    compare: tuple[Path, ...] = ()  # `curiosom experiment` output dirs the dashboard can overlay
    agent: dict[str, Any] = Field(default_factory=dict)  # extra brain.AgentConfig fields
    robot_options: dict[str, Any] = Field(default_factory=dict)  # backend keyword arguments

    @model_validator(mode="after")
    def _check(self) -> "Settings":
        if not is_loopback(self.host) and self.token is None:
            raise ValueError(
                f"refusing to bind {self.host!r} without a configured token: set `token` in the "
                f"--config file or {TOKEN_ENV} (at least {MIN_TOKEN_LEN} characters)"
            )
        return self

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)

    def public(self) -> dict[str, Any]:
        """The settings as JSON, without the secret."""
        out = self.model_dump(mode="json", exclude={"token"})
        out["token_configured"] = self.token is not None
        return out


def load_settings(config_file: Path | None, overrides: dict[str, Any],
                  env: dict[str, str] | None = None) -> Settings:
    """Merge the TOML file, the environment and the flags; raise BadConfigError on bad input.

    ``overrides`` holds only the flags the user actually gave (None means "not given").
    """
    env = dict(os.environ) if env is None else env
    values: dict[str, Any] = {}
    if config_file is not None:
        try:
            data = tomllib.loads(Path(config_file).read_text())
        except OSError as exc:
            raise BadConfigError(f"cannot read config file {config_file}: {exc.strerror}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise BadConfigError(f"config file {config_file}: {exc}") from exc
        if "servos" in data:
            # A robot description, not a settings file: the real robot built from it.
            data = {"robot": "dynamixel", "robot_options": {"config": str(config_file)}}
        values.update(data)
    if env.get(TOKEN_ENV):
        values["token"] = env[TOKEN_ENV]
    if "data_dir" not in values and "data_dir" not in overrides:
        values["data_dir"] = default_data_dir(env)
    values.update({k: v for k, v in overrides.items() if v is not None})
    try:
        return Settings(**values)
    except ValidationError as exc:
        raise BadConfigError(_one_line(exc)) from exc


def _one_line(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        parts.append(f"{where}: {msg}" if where else msg)
    return "; ".join(parts)
