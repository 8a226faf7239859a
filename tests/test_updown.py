"""L7 up/down sight (docs/algorithm.md): a 3-axis body on the full-sphere grid, on real MuJoCo."""
from __future__ import annotations

import asyncio
import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from brain import Agent, AgentConfig, tilt_axes_problem
from core.checkpoint import CheckpointMismatchError, check_compatible
from hardware.sim import SimRobot
from hardware.sim.scripts import SCRIPTS, run_script
from lab.evaluate import evaluate_run, target_state
from lab.updown import blindness, upright_states
from server.cli import main as cli_main
from server.persistence import read_checkpoint
from tests.fakes import daemon


def _cli(capsys: pytest.CaptureFixture, *args: str) -> subprocess.CompletedProcess:
    code = cli_main(list(args))
    cap = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, cap.out, cap.err)


def _refused(p: subprocess.CompletedProcess, *words: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and " INFO " not in ln]
    assert len(lines) == 1, p.stderr
    for w in words:
        assert w in lines[0], lines[0]


def _train(capsys, out: Path, *extra: str, iterations: int = 12) -> subprocess.CompletedProcess:
    return _cli(capsys, "train", "--fast", "--iterations", str(iterations), "--seed", "1", "--no-progress",
                "--no-plots", "--checkpoint-every", "0", "--out", str(out), *extra)


@pytest.fixture(scope="module")
def sitting_reading() -> np.ndarray:
    """The 3-axis reading of the simulated Bioloid after its scripted sit-up (ground truth: sitting)."""
    async def go() -> tuple[np.ndarray, str]:
        robot = SimRobot(tilt_axes=3, seed=4)
        await robot.connect()
        try:
            obs = (await run_script(robot, SCRIPTS["back_to_sitting"]))[-1]
        finally:
            await robot.close()
        return np.asarray(obs.tilt, dtype=float), str(obs.extra["posture"])

    tilt, posture = asyncio.run(go())
    assert posture == "sitting" and tilt.shape == (3,) and tilt[2] > 0.9
    return tilt


def test_sitting_and_head_down_are_different_states_only_with_three_axes(sitting_reading):
    head_down = sitting_reading * np.array([1.0, 1.0, -1.0])  # the same body upside down
    sphere = Agent(AgentConfig(grid="13x6S"))
    s = sphere.space
    sit = s.state_of(s.global_from_sensors(sitting_reading))[0]
    down = s.state_of(s.global_from_sensors(head_down))[0]
    assert sit == target_state(sphere, "sitting") and down == target_state(sphere, "head") and sit != down
    assert s.k[sit][0] == 1 and s.k[down][0] == s.n_theta  # the rings at the two poles
    # A 2-axis sensor reads the two alike: the thesis's up/down blindness (section 6.1.2).
    hemi = Agent(AgentConfig(grid="13x3s"))
    h = hemi.space
    assert h.state_of(h.global_from_sensors(sitting_reading[:2]))[0] == \
        h.state_of(h.global_from_sensors(head_down[:2]))[0] == target_state(hemi, "sitting")


def test_lying_targets_on_the_equator_take_the_side_the_body_lies_in():
    agent = Agent(AgentConfig(grid="13x6S"))
    s = agent.space
    back = target_state(agent, "back")  # no mass yet: the upper ring (ring 3) is the first candidate
    below = s.state_of(s.global_from_sensors(np.array([0.0, -1.0, -0.02])))[0]
    assert s.k[back][0] == 3 and s.k[below][0] == 4
    agent.som.m[below] = 2.0  # the body has been found lying just below the equator
    assert target_state(agent, "back") == below


def test_three_axis_train_and_evaluate_on_the_bioloid(tmp_path: Path, capsys):
    out = tmp_path / "run"
    p = _train(capsys, out, "--tilt-axes", "3", "--grid", "13x6S", "--json")
    assert p.returncode == 0, p.stderr
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["sim"]["tilt_axes"] == 3 and cfg["agent"]["grid"] == "13x6S"
    header, arrays = read_checkpoint(out / "brain.npz")
    assert header["robot"]["tilt_axes"] == 3  # checkpoints record the axes
    agent = Agent.from_state(header["agent"], arrays)
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 12 and rows[0]["posture"] == "back"
    for r in rows:
        assert len(r["tilt"]) == 3 and len(r["sensor_up"]) == 3
        g = agent.space.global_from_sensors(np.array(r["tilt"]))
        assert r["state"] == agent.space.state_of(g)[0]  # the state came from all three axes
    res = evaluate_run(out, trials=1, max_steps=2)
    assert res["targets"]["sitting"] != res["targets"]["head"]
    assert set(res["directions"]) >= {"back->right", "back->sitting", "roll cw"}
    b = blindness(out)
    assert b["tilt_axes"] == 3 and b["iterations"] == 12 and b["sitting_state"] != b["head_state"]
    assert b["in_sitting"] >= b["in_sitting_head_up"] + b["in_sitting_head_down"]
    assert b["in_upright_head_down"] == 0  # with 3 axes a head-down reading is never an upright state


def test_upright_states_are_the_head_up_polar_rings():
    for grid in ("13x3s", "13x6S"):
        space = Agent(AgentConfig(grid=grid)).space
        assert sorted({int(space.k[i][0]) for i in upright_states(space)}) == [1, 2]  # 15 and 45 degrees
    assert upright_states(Agent(AgentConfig()).space) == set()


def test_grid_and_axes_must_agree(tmp_path: Path, capsys):
    _refused(_train(capsys, tmp_path / "a", "--tilt-axes", "3"), "grid 5x5 reads 2 tilt axes", "13x6S")
    _refused(_train(capsys, tmp_path / "b", "--tilt-axes", "3", "--grid", "13x3s"), "grid 13x3s")
    _refused(_train(capsys, tmp_path / "c", "--grid", "13x6S"), "needs a 3-axis tilt")
    assert not any((tmp_path / n).exists() for n in "abc")  # nothing was written
    assert tilt_axes_problem("13x6S", 3) is None and tilt_axes_problem("5x5", 2) is None
    assert tilt_axes_problem("5x5x3", 3) and tilt_axes_problem("13x6S", 2)
    with pytest.raises(ValueError, match="3-axis"):  # never a silent guess of the sign of z
        Agent(AgentConfig(grid="13x6S")).space.global_from_sensors(np.zeros(2))


def test_a_brain_does_not_change_axes(tmp_path: Path, capsys):
    two, three = tmp_path / "two", tmp_path / "three"
    assert _train(capsys, two, iterations=3).returncode == 0
    assert _train(capsys, three, "--tilt-axes", "3", "--grid", "13x6S", iterations=3).returncode == 0
    _refused(_train(capsys, tmp_path / "x", "--tilt-axes", "3", "--brain", str(two), iterations=2),
             "learned with a 2-axis tilt sensor, this body has 3")
    _refused(_train(capsys, tmp_path / "y", "--brain", str(three), iterations=2),
             "learned with a 3-axis tilt sensor, this body has 2")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    # the daemon's resume check says the same
    header = read_checkpoint(two / "brain.npz")[0]
    want = {"grid": "5x5", "robot": {**header["robot"], "tilt_axes": 3}}
    with pytest.raises(CheckpointMismatchError, match="2-axis tilt sensor, this robot has 3"):
        check_compatible(header, want, two / "brain.npz")
    old = {**header, "robot": {k: v for k, v in header["robot"].items() if k != "tilt_axes"}}
    check_compatible(old, {"grid": "5x5", "robot": header["robot"]}, two / "brain.npz")  # before: 2 axes
    # evaluate rebuilds the body the run's config names; a config that contradicts the grid is refused
    cfg = json.loads((three / "config.json").read_text())
    cfg["sim"]["tilt_axes"] = 2
    (three / "config.json").write_text(json.dumps(cfg))
    _refused(_cli(capsys, "evaluate", str(three), "--trials", "1"), "needs a 3-axis tilt")


def test_daemon_runs_a_three_axis_body(tmp_path: Path, capsys):
    _refused(_cli(capsys, "run", "--data-dir", str(tmp_path / "d"), "--tilt-axes", "3", "--fast", "--no-viser"),
             "grid 5x5 reads 2 tilt axes")
    _refused(_cli(capsys, "run", "--data-dir", str(tmp_path / "d"), "--grid", "13x6S", "--fast", "--no-viser"),
             "needs a 3-axis tilt")
    _refused(_cli(capsys, "run", "--data-dir", str(tmp_path / "d"), "--robot", "dynamixel", "--tilt-axes", "3",
                  "--no-viser"), "--tilt-axes is for the simulator")
    assert not (tmp_path / "d").exists()  # refused before the data directory was made
    auth = {"Authorization": "Bearer " + "t" * 32}
    with daemon(tmp_path / "ok", paused=True, grid="13x6S", robot_options={"tilt_axes": 3}) as (client, runtime):
        st = client.get("/api/status").json()
        assert st["robot"]["tilt_axes"] == 3
        cfg = client.get("/api/config").json()
        assert cfg["robot"]["tilt_axes"] == 3 and cfg["agent"]["grid"] == "13x6S"
        geo = client.get("/api/maps").json()["geometry"]
        assert geo["projection"] == "azimuthal" and geo["n"] == 52 and geo["ring_sizes"][0] == geo["ring_sizes"][-1]
        assert client.post("/api/resume", headers=auth).json()["mode"] == "learning"
        end = time.monotonic() + 60
        while runtime.agent.iteration < 3:
            assert time.monotonic() < end, "no iterations within 60 s"
            time.sleep(0.05)
        client.post("/api/pause", headers=auth)
        # the named posture's up vector: sitting is the ring at the head-up pole
        r = client.post("/api/goto", headers=auth, json={"posture": "sitting"})
        assert r.status_code == 200 and r.json()["goto"]["target"] == target_state(runtime.agent, "sitting")
        # ... and "head" (standing on it) is a target of its own here
        pv = client.get("/api/goto/preview", params={"posture": "head"})
        assert pv.status_code == 200 and pv.json()["target"] == target_state(runtime.agent, "head")
        assert pv.json()["target"] != target_state(runtime.agent, "sitting")
        assert client.post("/api/checkpoint", headers=auth).status_code == 200
    assert read_checkpoint(tmp_path / "ok" / "brain.npz")[0]["robot"]["tilt_axes"] == 3
    # The 3D view's go-to drop-down offers "head" too (on a 2-axis body it does not).
    with daemon(tmp_path / "view", paused=True, grid="13x6S", robot_options={"tilt_axes": 3},
                viser=True, viser_port=0) as (client, runtime):
        bridge = getattr(client.app.state, "view", None)
        view = bridge.view if bridge is not None else None
        assert view is not None, "the daemon did not start the 3D view"
        assert "head" in view._dd_posture.options and "sitting" in view._dd_posture.options


def test_a_two_axis_daemon_refuses_the_head_posture_with_a_reason(tmp_path: Path):
    auth = {"Authorization": "Bearer " + "t" * 32}
    with daemon(tmp_path / "d", paused=True) as (client, runtime):
        before = client.get("/api/status").json()
        for r in (client.post("/api/goto", headers=auth, json={"posture": "head"}),
                  client.get("/api/goto/preview", params={"posture": "head"})):
            assert 400 <= r.status_code < 500
            assert "3-axis" in r.text and "sitting" in r.text, r.text
        after = client.get("/api/status").json()
        assert after["mode"] == before["mode"] == "paused" and after["goto"] is None
        # an unknown name is still refused by the schema
        assert client.post("/api/goto", headers=auth, json={"posture": "upside-down"}).status_code == 422
