"""The learner flags on `curiosom train` and `curiosom run`, checkpoints and /api/config (issue 12)."""
from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

import pytest

from brain import Agent
from brain.learner import PRESETS
from hardware.sim import CRAWLER_XML
from server.cli import main as cli_main
from server.learner_flags import add_learner_arguments, explicit_options, learner_options, with_learner
from server.persistence import read_checkpoint
from tests.fakes import daemon, settings_for


def _cli(capsys: pytest.CaptureFixture, *args: str) -> subprocess.CompletedProcess:
    code = cli_main(list(args))
    cap = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, cap.out, cap.err)


def _train(capsys, out: Path, *extra: str, iterations: int = 30) -> subprocess.CompletedProcess:
    return _cli(capsys, "train", "--fast", "--iterations", str(iterations), "--seed", "2", "--model",
                str(CRAWLER_XML), "--no-progress", "--no-plots", "--checkpoint-every", "0", "--out", str(out), *extra)


def _one_error_line(p: subprocess.CompletedProcess, *words: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, p.stderr
    for w in words:
        assert w in lines[0], lines[0]


def _agent_cfg(run: Path) -> dict:
    return read_checkpoint(run / "brain.npz")[0]["agent"]["config"]


def test_train_records_the_learner_and_converts_or_refuses(tmp_path: Path, capsys):
    thesis = tmp_path / "thesis"
    assert _train(capsys, thesis, "--learner", "thesis").returncode == 0
    assert _agent_cfg(thesis)["learner"] == "thesis"
    assert json.loads((thesis / "config.json").read_text())["agent"]["learner"] == "thesis"
    ext = tmp_path / "ext"
    assert _train(capsys, ext, "--brain", str(thesis), "--learner", "extended").returncode == 0
    cfg = _agent_cfg(ext)
    assert cfg["learner"] == "extended" and all(cfg[k] == v for k, v in PRESETS["extended"].items())
    # extended differs from thesis in the go-to only (G1 + G3), which keeps no state between
    # go-tos: it converts back as well, with the learned arrays as they were
    back = tmp_path / "back"
    assert _train(capsys, back, "--brain", str(ext), "--learner", "thesis", iterations=1).returncode == 0
    assert _agent_cfg(back)["learner"] == "thesis" and not _agent_cfg(back)["goto_adapt"]
    # a learner that learns otherwise (L2) converts from thesis but not back to it
    l2 = tmp_path / "l2"
    assert _train(capsys, l2, "--brain", str(thesis), "--learner", "thesis", "--sa-mass").returncode == 0
    assert _agent_cfg(l2)["learner"] == "custom"
    p = _train(capsys, tmp_path / "refused", "--brain", str(l2), "--learner", "extended")
    _one_error_line(p, "custom learner", "extended learner", "sa_mass")
    # No learner flag: a checkpoint continues as the learner it was made by.
    same = tmp_path / "same"
    assert _train(capsys, same, "--brain", str(ext)).returncode == 0
    assert _agent_cfg(same)["learner"] == "extended"
    assert not (tmp_path / "refused").exists()


def test_option_flags_and_their_bad_values(tmp_path: Path, capsys):
    run = tmp_path / "opts"
    p = _train(capsys, run, "--edge-postures", "--edge-threshold", "0.2", "--sa-mass", "--chooser", "conn",
               "--ts-init", "per_neighbour", "--json", iterations=40)
    assert p.returncode == 0, p.stderr
    cfg = _agent_cfg(run)
    assert (cfg["edge_postures"], cfg["edge_threshold"], cfg["sa_mass"], cfg["chooser"], cfg["ts_init"]) == (
        True, 0.2, True, "conn", "per_neighbour") and cfg["learner"] == "custom"
    arrays = read_checkpoint(run / "brain.npz")[1]
    assert {"edge.x", "som.m_sa", "planner.reach"} <= set(arrays)
    with pytest.raises(SystemExit) as exc:
        _train(capsys, tmp_path / "a", "--edge-threshold", "-1")
    assert exc.value.code == 2 and "--edge-threshold" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        _train(capsys, tmp_path / "b", "--learner", "best")
    assert exc.value.code == 2 and "--learner" in capsys.readouterr().err
    _one_error_line(_train(capsys, tmp_path / "c", "--fail-value", "stay", "--transition-model", "full"),
                    "full model already")
    _one_error_line(_train(capsys, tmp_path / "d", "--goto-retry", "--transition-model", "full"),
                    "goto_retry")
    # the full model without --learner is the thesis learner (the default's G3 needs the success
    # model); naming extended with it is refused with one line
    full = tmp_path / "full"
    assert _train(capsys, full, "--transition-model", "full").returncode == 0
    assert _agent_cfg(full)["transition_model"] == "full" and not _agent_cfg(full)["goto_adapt"]
    _one_error_line(_train(capsys, tmp_path / "e", "--learner", "extended", "--transition-model", "full"),
                    "goto_adapt", "extended learner")
    assert not any((tmp_path / d).exists() for d in "abcde")


def _parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_learner_arguments(p, chooser=True)
    return p.parse_args(list(argv))


def test_run_flags_merge_into_agent_settings(tmp_path: Path):
    s = settings_for(tmp_path, agent={"sa_mass": True, "chooser": "acw0"})
    # no --learner: the default preset (extended), then [agent]
    assert with_learner(s, _parse()).agent == {**PRESETS["extended"], "sa_mass": True, "chooser": "acw0"}
    # a named preset is a flag, and flags win over [agent] (which names no chooser here)
    assert with_learner(s, _parse("--learner", "thesis")).agent == {**PRESETS["thesis"], "chooser": "acw0"}
    # the default gives way to thesis under the full model, whose plan G3 cannot adapt
    full = settings_for(tmp_path, agent={"transition_model": "full"})
    assert with_learner(full, _parse()).agent == {"transition_model": "full"}
    merged = with_learner(s, _parse("--learner", "extended", "--chooser", "ra")).agent
    assert merged == {**PRESETS["extended"], "chooser": "ra"}  # the flags win over [agent]
    # each flag gives its option (learner_options puts them over the default preset's)
    assert learner_options(_parse("--decay-start")) == {**PRESETS["extended"], "decay_start": True}
    assert explicit_options(_parse("--decay-start")) == {"decay_start": True}
    assert explicit_options(_parse("--goto-retry")) == {"goto_retry": True}
    assert explicit_options(_parse("--goto-adapt")) == {"goto_adapt": True}
    assert explicit_options(_parse("--train-x", "goal")) == {"train_x": "goal"}
    with pytest.raises(SystemExit):
        _parse("--train-x", "target")
    assert explicit_options(_parse("--freeze-every", "200", "--freeze-for", "50")) == {"freeze_every": 200,
                                                                                     "freeze_for": 50}
    for bad in ("-1", "2.5", "x"):
        with pytest.raises(SystemExit):
            _parse("--freeze-for", bad)
    assert explicit_options(_parse("--rehearse-every", "200", "--rehearse-for", "50")) == {"rehearse_every": 200,
                                                                                         "rehearse_for": 50}
    for bad in ("-1", "2.5", "x"):
        with pytest.raises(SystemExit):
            _parse("--rehearse-every", bad)
    assert explicit_options(_parse("--radius-scale", "0.5")) == {"radius_scale": 0.5}
    for bad in ("0", "-2", "inf", "nan", "x"):
        with pytest.raises(SystemExit):
            _parse("--radius-scale", bad)
    assert explicit_options(_parse("--edge-postures", "--edge-use", "goto")) == {"edge_postures": True,
                                                                                "edge_use": "goto"}


def test_api_config_says_which_learner_runs(tmp_path: Path):
    with daemon(tmp_path / "a", paused=True, agent=dict(PRESETS["extended"])) as (client, _):
        cfg = client.get("/api/config").json()
        assert cfg["learner"] == "extended" and cfg["agent"]["learner"] == "extended"
        assert cfg["learner_differs"] == {"goto_widen": True, "goto_adapt": True, "record_landings": True,
                                         "goto_landings": True}
        assert cfg["learner_beyond"] == {}  # nothing on top of the preset
    with daemon(tmp_path / "e", paused=True, agent={**PRESETS["extended"], "lam": 0.9, "chooser": "ra"}) as (client, _):
        cfg = client.get("/api/config").json()
        assert cfg["learner"] == "extended"  # a parameter and a thesis chooser keep the preset's name
        assert cfg["learner_beyond"] == {"lam": 0.9, "chooser": "ra"}
        assert cfg["learner_differs"] == {"goto_widen": True, "goto_adapt": True, "record_landings": True,
                                         "goto_landings": True, "lam": 0.9, "chooser": "ra"}
    with daemon(tmp_path / "b", paused=True) as (client, _):
        cfg = client.get("/api/config").json()
        assert cfg["learner"] == "thesis" and cfg["learner_differs"] == {} == cfg["learner_beyond"]
    with daemon(tmp_path / "c", paused=True, agent={"freeze_every": 200, "freeze_for": 50, "lam": 0.9}) as (client, _):
        cfg = client.get("/api/config").json()
        assert cfg["learner"] == "custom"
        assert cfg["learner_differs"] == {"freeze_every": 200, "freeze_for": 50, "lam": 0.9} == cfg["learner_beyond"]


def test_daemon_learns_with_every_option_and_resumes_its_checkpoint(tmp_path: Path):
    import time

    from tests.test_learner_options import ALL_ON

    opts = {**ALL_ON, "edge_threshold": 0.0}  # every arrival earns its edge: settle moves happen early
    auth = {"Authorization": "Bearer " + "t" * 32}
    with daemon(tmp_path, paused=True, agent=opts) as (client, runtime):
        assert client.post("/api/resume", headers=auth).json()["mode"] == "learning"
        end = time.monotonic() + 60
        while runtime.agent.settles < 1 or runtime.agent.iteration < 12:
            assert time.monotonic() < end, "no settle move within 60 s"
            time.sleep(0.05)
        client.post("/api/pause", headers=auth)
        assert client.post("/api/checkpoint", headers=auth).status_code == 200
        it = runtime.agent.iteration
    with daemon(tmp_path, paused=True, agent=opts) as (client, runtime):
        assert runtime.agent.iteration >= it and runtime.agent.config.learner == "custom"
    with pytest.raises(Exception, match="learner"):
        with daemon(tmp_path, paused=True):  # the thesis learner may not continue it
            pass


def test_train_defaults_to_the_extended_preset_which_keeps_the_runs_chooser(tmp_path: Path, capsys):
    # extended: the thesis's learning with G1 + G3 in go-to (learner-confirm-30) and G6's record and
    # go-to (learner-goto-landings), no chooser of its own
    assert PRESETS["extended"] == {**PRESETS["thesis"], "goto_widen": True, "goto_adapt": True,
                                   "record_landings": True, "goto_landings": True}
    assert _train(capsys, tmp_path / "d").returncode == 0  # no --learner: the default
    cfg = _agent_cfg(tmp_path / "d")
    assert cfg["learner"] == "extended" and cfg["chooser"] == "ac" and cfg["goto_widen"] and cfg["goto_adapt"]
    assert cfg["record_landings"] and cfg["goto_landings"]
    assert json.loads((tmp_path / "d/config.json").read_text())["agent"]["learner"] == "extended"
    # the thesis's own choosers stay the preset's learner (Experiment 2's RA, with either)
    for learner in ("extended", "thesis"):
        run = tmp_path / f"r-{learner}"
        assert _train(capsys, run, "--learner", learner, "--chooser", "ra").returncode == 0
        assert (_agent_cfg(run)["learner"], _agent_cfg(run)["chooser"]) == (learner, "ra")
    # an extension chooser makes it another learner
    assert _train(capsys, tmp_path / "m", "--learner", "extended", "--chooser", "mass").returncode == 0
    assert _agent_cfg(tmp_path / "m")["learner"] == "custom"
    # the daemon's settings get the same options from the preset, and no chooser
    ns = argparse.Namespace(learner=None, chooser=None, **{k: None for k in PRESETS["thesis"]})
    assert learner_options(ns) == PRESETS["extended"] and "chooser" not in learner_options(ns)


def test_thesis_parameter_flags_reach_the_brain_and_bad_values_get_one_line(tmp_path: Path, capsys):
    run = tmp_path / "caps"
    p = _train(capsys, run, "--max-tsa", "100", "--max-ts", "1000", "--gamma", "0.95", "--lam", "0.7", "--xi", "2.5")
    assert p.returncode == 0, p.stderr
    cfg = _agent_cfg(run)
    assert (cfg["max_tsa"], cfg["max_ts"], cfg["gamma"], cfg["lam"], cfg["xi"]) == (100, 1000, 0.95, 0.7, 2.5)
    assert cfg["learner"] == "extended"  # parameters are not learner options: still the (default) preset
    header, arrays = read_checkpoint(run / "brain.npz")
    agent = Agent.from_state(header["agent"], arrays)  # the brain that continues uses them
    assert (agent.planner.max_tsa, agent.planner.max_ts, agent.planner.gamma, agent.som.lam, agent.som.xi) == (
        100, 1000, 0.95, 0.7, 2.5)
    thesis = tmp_path / "thesis"
    assert _train(capsys, thesis, "--learner", "thesis").returncode == 0
    assert _agent_cfg(thesis)["learner"] == "thesis"
    assert (_agent_cfg(thesis)["max_tsa"], _agent_cfg(thesis)["gamma"]) == (20, 0.9)
    # --brain continues with the new value of a parameter given on the command line.
    more = tmp_path / "more"
    assert _train(capsys, more, "--brain", str(thesis), "--max-tsa", "40").returncode == 0
    assert _agent_cfg(more)["max_tsa"] == 40 and _agent_cfg(more)["max_ts"] == 200
    _one_error_line(_train(capsys, tmp_path / "a", "--gamma", "1"), "gamma must be in [0, 1)")
    _one_error_line(_train(capsys, tmp_path / "b", "--max-tsa", "1"), "max_tsa must be >= 2")
    _one_error_line(_train(capsys, tmp_path / "d", "--xi", "-1"), "xi must be finite and >= 0")
    with pytest.raises(SystemExit) as exc:
        _train(capsys, tmp_path / "c", "--lam", "nan")
    assert exc.value.code == 2 and "--lam" in capsys.readouterr().err
    assert not any((tmp_path / d).exists() for d in "abcd")


def test_run_parameter_flags_merge_into_agent_settings(tmp_path: Path):
    from server.learner_flags import add_parameter_arguments

    p = argparse.ArgumentParser()
    add_learner_arguments(p, chooser=True)
    add_parameter_arguments(p)
    s = settings_for(tmp_path, agent={"max_tsa": 50, "gamma": 0.8})
    merged = with_learner(s, p.parse_args(["--max-tsa", "100"])).agent
    # the flag wins over [agent]; the rest is kept, on the default preset's options
    assert merged == {**PRESETS["extended"], "max_tsa": 100, "gamma": 0.8}
