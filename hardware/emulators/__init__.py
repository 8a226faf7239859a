"""Emulated robot hardware on pseudo-terminals, for tests and end-to-end runs.

    from hardware.emulators import emulated_robot
    with emulated_robot(tmp_path) as rig:          # AX-12A bus + Arduino, both on ptys
        robot = DynamixelRobot.from_config(rig.config_path)
        # or: subprocess ["curiosom", "run", "--robot", "dynamixel", "--config", rig.config_path]
        rig.servos.set_temperature(3, 75)           # inject faults while it runs
        rig.accel.set_mg(0, -1000)                  # lie on the back

The emulators run in threads of the calling process; the config file points at their stable
port links, so another process can open them too. They live in the installed package (not in
tests/) because ``curiosom bench hardware`` drives them too; ``tests.emulators`` re-exports them.
"""
from __future__ import annotations

import copy
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hardware.config import dump_toml, parse_config
from hardware.emulators.arduino import ArduinoAccelEmulator
from hardware.emulators.ax12 import AX12Emulator

EMULATED_TOML = Path(__file__).resolve().parent / "emulated.toml"

__all__ = ["AX12Emulator", "ArduinoAccelEmulator", "EmulatedRig", "EMULATED_TOML",
           "emulated_robot", "start_emulated_robot", "write_config"]


@dataclass
class EmulatedRig:
    """Both emulators and the config file that points at them."""

    servos: AX12Emulator
    accel: ArduinoAccelEmulator
    config_path: Path

    def stop(self) -> None:
        self.servos.stop()
        self.accel.stop()


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def write_config(path: Path, servo_port: str, accel_port: str, template: Path = EMULATED_TOML,
                 overrides: dict[str, Any] | None = None) -> Path:
    """Copy ``template`` with the ports (and any overrides) replaced; validated before writing."""
    data = tomllib.loads(template.read_text())
    data = _merge(data, {"bus": {"port": servo_port}, "accelerometer": {"port": accel_port}})
    if overrides:
        data = _merge(data, overrides)
    parse_config(data, str(path))
    path.write_text(dump_toml(data, header=f"Written by hardware.emulators from {template.name}."))
    return path


def start_emulated_robot(tmp_dir: str | Path, *, template: Path = EMULATED_TOML,
                         overrides: dict[str, Any] | None = None, speed_scale: float = 10.0,
                         mg: tuple[int, ...] = (0, -1000), rate_hz: float = 100.0) -> EmulatedRig:
    """Start an AX-12A bus with the template's servo ids and an Arduino; write the config.

    Default tilt ``mg=(0, -1000)`` is the robot lying on its back. Call ``rig.stop()``.
    """
    tmp = Path(tmp_dir)
    tmp.mkdir(parents=True, exist_ok=True)
    ids = [s["id"] for s in tomllib.loads(template.read_text())["servos"]]
    servos = AX12Emulator(ids, link_path=str(tmp / "ttyDXL"), speed_scale=speed_scale).start()
    accel = ArduinoAccelEmulator(mg, rate_hz=rate_hz, link_path=str(tmp / "ttyACCEL")).start()
    try:
        path = write_config(tmp / "emulated.toml", servos.port, accel.port, template, overrides)
    except BaseException:
        servos.stop()
        accel.stop()
        raise
    return EmulatedRig(servos, accel, path)


@contextmanager
def emulated_robot(tmp_dir: str | Path, **kwargs: Any) -> Iterator[EmulatedRig]:
    """``start_emulated_robot`` as a context manager."""
    rig = start_emulated_robot(tmp_dir, **kwargs)
    try:
        yield rig
    finally:
        rig.stop()
