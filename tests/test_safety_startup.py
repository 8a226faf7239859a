"""Refused starts: one line on stderr and exit status 2, before anything moves.

Each case runs ``curiosom run`` through ``server.cli.main`` (the same code as the console
script); a start that is not refused would go on to serve, so ``--iterations 1`` bounds it.
"""
from __future__ import annotations

import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from server import run
from server.cli import main
from server.persistence import Store, checkpoint_header, encode_checkpoint, read_checkpoint, robot_identity
from server.settings import Settings
from tests.test_safety_storage import Disk, small_disk  # noqa: F401  (fixture)


def start(data: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    rc = main(["run", "--data-dir", str(data), "--port", "0", "--no-viser", "--fast",
               "--iterations", "1", "--grid", "3x3"])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return rc, err


def refused(data: Path, capsys: pytest.CaptureFixture[str], *words: str) -> str:
    rc, err = start(data, capsys)
    assert rc == 2 and len(err) == 1, (rc, err)
    assert err[0].startswith("curiosom: error: ")
    for w in words:
        assert w in err[0], err[0]
    return err[0]


@pytest.fixture
def real_disk(small_disk: Disk) -> Path:  # noqa: F811
    if not small_disk.real:
        pytest.skip("needs a real small filesystem (mount is not allowed here)")
    return small_disk.path


def test_full_data_dir(real_disk: Path, capsys) -> None:
    data = real_disk / "data"
    data.mkdir()
    Disk(real_disk, True, pytest.MonkeyPatch()).fill()
    refused(data, capsys, str(data), "No space left on device")
    assert not (data / "brain.npz").exists()


@pytest.fixture
def read_only(real_disk: Path) -> Iterator[Path]:
    (real_disk / "data").mkdir()
    subprocess.run(["mount", "-o", "remount,ro", str(real_disk)], check=True)
    yield real_disk / "data"


def test_read_only_data_dir(read_only: Path, capsys) -> None:
    refused(read_only, capsys, str(read_only), "Read-only file system")


def test_bad_agent_table_is_refused_before_the_data_directory_exists(tmp_path: Path, capsys) -> None:
    cfg = tmp_path / "curiosom.toml"
    cfg.write_text('[agent]\nradius_scale = "x"\n')
    data = tmp_path / "data"
    rc = main(["run", "--config", str(cfg), "--data-dir", str(data), "--port", "0", "--no-viser", "--fast",
               "--iterations", "1", "--grid", "3x3"])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert rc == 2 and err == ["curiosom: error: [agent]: radius_scale must be a number, got 'x'"], (rc, err)
    assert not data.exists()  # no token, no database: nothing of the refused start is left


def test_bad_learner_flags_are_named_as_flags_and_refused_before_the_data_directory_exists(
        tmp_path: Path, capsys) -> None:
    data = tmp_path / "data"
    rc = main(["run", "--rehearse-every", "10", "--rehearse-for", "10", "--data-dir", str(data), "--port", "0",
               "--no-viser", "--fast", "--iterations", "1", "--grid", "3x3"])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert rc == 2 and err == ["curiosom: error: learner flags: rehearse_for must be in 1..rehearse_every - 1 "
                               "(and both 0 for no rehearsal), got rehearse_every=10, rehearse_for=10"], (rc, err)
    assert not data.exists()


def test_brain_that_is_a_directory(tmp_path: Path, capsys) -> None:
    data = tmp_path / "data"
    (data / "brain.npz").mkdir(parents=True)
    refused(data, capsys, "brain.npz is a directory")


def write_brain(data: Path, iterations: tuple[int, ...] = (1, 2), agent: dict | None = None) -> Settings:
    """Real checkpoints of this run's brain (sim robot, 3x3) at the given iterations."""
    settings = Settings(data_dir=data, grid="3x3", fast=True, viser=False, token="t" * 32, agent=agent or {})
    robot = run.make_robot(settings)
    store = Store(data)
    resume = store.open_run({"grid": "3x3", "robot": robot_identity(robot.info)})
    agent, _ = run.make_agent(settings, robot.info, resume)
    for it in iterations:
        agent_header, arrays = agent.to_state()
        h = checkpoint_header(agent_header, iteration=it, grid="3x3", robot=robot_identity(robot.info))
        store.commit(None, h, {k: np.asarray(v) for k, v in arrays.items()})
    store.close()
    return settings


def damage(path: Path, drop: str | None = None, reshape: str | None = None) -> None:
    header, arrays = read_checkpoint(path)
    if drop:
        del arrays[drop]
    if reshape:
        arrays[reshape] = np.zeros((2, 2))
    path.write_bytes(encode_checkpoint(header, arrays))


@pytest.mark.parametrize("how", [{"drop": "visits"}, {"reshape": "som.x"}])
def test_damaged_checkpoint_falls_back_to_prev(tmp_path: Path, how: dict) -> None:
    data = tmp_path / "data"
    settings = write_brain(data)
    damage(data / "brain.npz", **how)
    *_, resume, _ = run.prepare(settings)
    assert resume.source == data / "brain.npz.prev" and resume.header["iteration"] == 1


@pytest.mark.parametrize("how, words", [({"drop": "visits"}, ("'visits' is missing",)),
                                        ({"reshape": "som.x"}, ("som.x", "shape (2, 2)"))])
def test_damaged_checkpoint_without_a_good_prev_is_refused(tmp_path: Path, capsys, how: dict,
                                                           words: tuple[str, ...]) -> None:
    data = tmp_path / "data"
    write_brain(data)
    damage(data / "brain.npz", **how)
    damage(data / "brain.npz.prev", **how)
    refused(data, capsys, "brain.npz", "damaged checkpoint", *words)


def test_a_checkpoint_of_another_learner_is_refused_as_such_not_as_damaged(tmp_path: Path, capsys) -> None:
    """A whole brain of another learner is not damaged: the start is refused with what to do,
    and never falls back to brain.npz.prev, which here is an older thesis brain that the
    default learner (extended) could read (it would silently drop the newer brain's learning)."""
    data = tmp_path / "data"
    write_brain(data, iterations=(1,))  # the thesis learner's: becomes brain.npz.prev below
    write_brain(data, iterations=(2,), agent={"train_x": "goal"})  # converted to L8: custom
    assert read_checkpoint(data / "brain.npz.prev")[0]["agent"]["config"]["learner"] == "thesis"
    before = {n: (data / n).read_bytes() for n in ("brain.npz", "brain.npz.prev")}
    line = refused(data, capsys, "brain.npz:", "made by the custom learner", "this run uses the extended learner",
                   "train_x", "--fresh")
    assert "damaged" not in line and "previous" not in line
    assert {n: (data / n).read_bytes() for n in before} == before
