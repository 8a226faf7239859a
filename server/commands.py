"""The commands every front end shares (REST, websocket, the 3D view's buttons)."""
from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from hardware.postures import NAMED_UP
from server.runtime import CommandError, Runtime

# NAMED_UP adds "head", a posture only a full-sphere (3-axis) state space can aim at; the
# runtime refuses it on a 2-axis body with its own message.
Posture = Literal[tuple(NAMED_UP)]  # type: ignore[valid-type]
Command = Literal["pause", "resume", "stop", "checkpoint", "goto"]


class Strict(BaseModel):
    # strict: "12" is not a state and true is not 1; extra fields are a typo, not a wish.
    model_config = ConfigDict(extra="forbid", strict=True)


def _exactly_one(schema: dict[str, Any]) -> None:
    """OpenAPI: exactly one of the four targets is given (not null). null counts as absent,
    so each branch requires its own field with its non-null schema."""
    props = schema.get("properties", {})
    branches = []
    for name in ("state", "k", "posture", "cancel"):
        spec = props.get(name, {})
        options = [o for o in spec.get("anyOf", [spec]) if o.get("type") != "null"]
        branches.append({"required": [name], "properties": {name: options[0] if len(options) == 1 else {"anyOf": options}}})
    schema["oneOf"] = branches


class GotoBody(Strict):
    """Exactly one of state, k, posture or cancel."""

    model_config = ConfigDict(extra="forbid", strict=True, json_schema_extra=_exactly_one)

    state: int | None = Field(None, ge=0, description="state index, 0-based")
    k: list[int] | None = Field(None, min_length=2, max_length=3, description="grid position, 1-based")
    posture: Posture | None = Field(None, description="named posture")
    cancel: Literal[True] | None = Field(None, description="cancel the running go-to")
    max_steps: int | None = Field(None, ge=1, le=10_000, description="step limit of this go-to")

    @model_validator(mode="after")
    def _one(self) -> "GotoBody":
        given = [n for n in ("state", "k", "posture", "cancel") if getattr(self, n) is not None]
        if len(given) != 1:
            raise ValueError(f"give exactly one of state, k, posture, cancel (got {given or 'none'})")
        if self.cancel and self.max_steps is not None:
            raise ValueError("max_steps makes no sense with cancel")
        return self


async def run_command(runtime: Runtime, cmd: str, goto: GotoBody | None = None) -> dict[str, Any]:
    """Execute one command; raises CommandError / InvalidTargetError."""
    result: dict[str, Any] = {}
    if cmd == "pause":
        runtime.pause()
    elif cmd == "resume":
        await runtime.resume()
    elif cmd == "stop":
        await runtime.stop()
    elif cmd == "checkpoint":
        result = await runtime.checkpoint()
    elif cmd == "goto":
        if goto is None:
            raise CommandError("goto needs a body: state, k, posture or cancel")
        if goto.cancel:
            runtime.cancel_goto()
        else:
            target = runtime.resolve_target(goto.state, goto.k, goto.posture)
            result = {"goto": runtime.goto(target, goto.max_steps)}
    else:  # the models only let the names above through
        raise CommandError(f"unknown command {cmd!r}")
    return {"mode": runtime.mode, **result}
