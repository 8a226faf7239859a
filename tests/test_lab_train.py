"""curiosom train: real MuJoCo runs on the small crawler body (4 servos) and the Bioloid."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from brain import Agent, AgentConfig
from hardware.sim import CRAWLER_XML, POSTURES
from lab.train import adapt_to_body, snapshot_points
from server.cli import main as cli_main
from server.persistence import check_compatible, read_checkpoint

ROOT = Path(__file__).resolve().parent.parent


def _cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "server.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)


def _train(out: Path, *extra: str, iterations: int = 60) -> subprocess.CompletedProcess:
    return _cli("train", "--fast", "--iterations", str(iterations), "--seed", "3", "--model", str(CRAWLER_XML),
                "--no-progress", "--out", str(out), *extra)


def _load_agent(run: Path) -> tuple[dict, Agent]:
    header, arrays = read_checkpoint(run / "brain.npz")
    return header, Agent.from_state(header["agent"], arrays)


def _metrics(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def crawler_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("train") / "run"
    p = _train(out, "--checkpoint-every", "25", "--json")
    assert p.returncode == 0, p.stderr
    return out


def test_train_writes_checkpoint_metrics_and_plots(crawler_run: Path):
    for name in ("brain.npz", "brain.npz.prev", "config.json", "metrics.jsonl", "snapshots.json",
                 "mass.png", "progress.png", "p_fail.png"):
        assert (crawler_run / name).stat().st_size > 0, name
    for name in ("mass.png", "progress.png", "p_fail.png"):
        assert (crawler_run / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = _metrics(crawler_run)
    assert [r["iteration"] for r in rows] == list(range(1, 61))
    assert rows[0]["success"] is None and rows[0]["goal"] is None  # nothing was attempted yet
    for prev, r in zip(rows, rows[1:]):
        assert r["prev_state"] == prev["state"] and r["goal"] == prev["next_goal"]  # the attempt made
        assert r["success"] == (r["state"] == r["goal"])
        assert r["posture"] in POSTURES  # the simulator's ground truth
        assert r["visited_states"] >= prev["visited_states"]
        assert 0.0 <= r["mean_p_fail"] <= 1.0 and r["reward_s"] >= 0 and r["reward_sa"] >= 0
    header, agent = _load_agent(crawler_run)
    assert header["iteration"] == agent.iteration == 60
    assert header["robot"]["dim_x"] == 4 and header["grid"] == "5x5"
    assert agent.metrics()["visited_states"] == rows[-1]["visited_states"] >= 2
    for key in ("visited_sa", "mean_p_fail", "p_fail_hist", "n_states", "n_sa"):
        assert rows[-1][key] == agent.metrics()[key], key  # the recorder's fast metrics are the brain's
    snaps = json.loads((crawler_run / "snapshots.json").read_text())
    assert [s["iteration"] for s in snaps] == [15, 30, 45, 60]
    assert np.allclose(snaps[-1]["mass"], agent.som.m)
    cfg = json.loads((crawler_run / "config.json").read_text())
    assert cfg["sim"]["model"].endswith("crawler.xml") and cfg["agent"]["dim_x"] == 4
    # the daemon accepts it as a pre-trained brain (curiosom run --brain RUN_DIR/brain.npz)
    check_compatible(header, {"grid": "5x5", "robot": {"kind": "sim", "name": "x", "dim_x": 4}},
                     crawler_run / "brain.npz", check_robot=False)


def test_checkpoint_resumes_with_brain(crawler_run: Path, tmp_path: Path):
    _, before = _load_agent(crawler_run)
    out = tmp_path / "more"
    p = _train(out, "--brain", str(crawler_run), iterations=20)
    assert p.returncode == 0, p.stderr
    header, after = _load_agent(out)
    assert after.iteration == 80
    rows = _metrics(out)
    assert rows[0]["iteration"] == 61 and rows[0]["success"] is None  # the old pending move was dropped
    assert after.metrics()["visited_states"] >= before.metrics()["visited_states"]
    # the transition counts went on from the old ones, they did not restart
    succ_fail = lambda a: a.planner.succ.sum() + a.planner.fail.sum()  # noqa: E731
    assert succ_fail(after) > succ_fail(before) > 0
    assert after.visits.sum() == before.visits.sum() + 20


def test_sigint_leaves_a_checkpoint_that_loads(tmp_path: Path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "train", "--fast", "--iterations", "1000000",
                             "--model", str(CRAWLER_XML), "--no-progress", "--no-plots", "--checkpoint-every",
                             "1000000", "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait until it is really iterating
            if (out / "metrics.jsonl").exists() and (out / "metrics.jsonl").stat().st_size > 0:
                break
            time.sleep(0.05)
        time.sleep(0.5)
        assert not (out / "brain.npz").exists()  # no periodic checkpoint: the one we get is from SIGINT
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    header, agent = _load_agent(out)
    rows = _metrics(out)
    assert agent.iteration == header["iteration"] == rows[-1]["iteration"] > 10
    assert agent.metrics()["visited_states"] == rows[-1]["visited_states"]


def _one_error_line(p: subprocess.CompletedProcess, *words: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("curiosom: error:"), p.stderr
    for w in words:
        assert w in lines[0], lines[0]


def _in_process(capsys: pytest.CaptureFixture, *args: str) -> subprocess.CompletedProcess:
    """The CLI without a new interpreter (importing the server takes seconds)."""
    code = cli_main(list(args))
    cap = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, cap.out, cap.err)


def test_bad_input_exits_2_with_one_line(crawler_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture):
    _one_error_line(_cli("train", "--fast", "--iterations", "5", "--model", str(tmp_path / "nope.xml"),
                         "--out", str(tmp_path / "a")), "not found", "nope.xml")

    def train(out: Path, *extra: str) -> subprocess.CompletedProcess:
        return _in_process(capsys, "train", "--fast", "--iterations", "5", "--model", str(CRAWLER_XML),
                           "--no-progress", "--out", str(out), *extra)

    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    _one_error_line(_in_process(capsys, "train", "--fast", "--model", str(bad), "--out", str(tmp_path / "b")),
                    "bad.xml")
    _one_error_line(train(tmp_path / "c", "--grid", "5y5"), "grid")
    _one_error_line(train(tmp_path / "d", "--grid", "7x7", "--brain", str(crawler_run)), "grid", "7x7")
    _one_error_line(train(tmp_path / "e", "--grid", "5x5x3"), "g3")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a checkpoint")
    _one_error_line(train(tmp_path / "f", "--brain", str(junk)), "junk.npz")
    _one_error_line(train(tmp_path / "g", "--brain", str(tmp_path / "missing.npz")), "not found")
    _one_error_line(train(crawler_run), "already holds a run")
    _one_error_line(train(tmp_path / "i", "--checkpoint-every", "-1"), "--checkpoint-every")
    p = _in_process(capsys, "train", "--fast", "--iterations", "5", "--remove-arm", "left", "--model",
                    str(CRAWLER_XML), "--out", str(tmp_path / "h"))
    _one_error_line(p, "shoulder")
    assert not any((tmp_path / d).exists() for d in "abcdefghi")


def test_pretrained_brain_drops_the_removed_arms_columns():
    names = [f"s{i}" for i in range(6)]
    x = np.arange(12.0).reshape(2, 6)
    header = {"robot": {"dim_x": 6, "servo_names": names}, "agent": {"config": {"dim_x": 6}}}
    agent_header, arrays, msg = adapt_to_body(header, {"som.x": x, "som.m": np.ones(2)}, ["s0", "s2", "s5"])
    assert agent_header["config"]["dim_x"] == 3 and header["agent"]["config"]["dim_x"] == 6
    assert np.array_equal(arrays["som.x"], x[:, [0, 2, 5]]) and np.array_equal(arrays["som.m"], np.ones(2))
    assert "s1, s3, s4" in msg
    same = adapt_to_body(header, {"som.x": x}, names)
    assert same[2] is None and same[1]["som.x"] is x
    # G6's and G9's recorded postures, their starts and the pending ones hold servos too
    rec = {"som.x": x, "land.x": x + 1, "land.kept_start": x + 2, "land.kept_x": x + 3,
           "pending_x": x[0], "pending_start": x[1]}
    _, arrays, _ = adapt_to_body(header, rec, ["s0", "s2", "s5"])
    for key, want in rec.items():
        assert np.array_equal(arrays[key], want[..., [0, 2, 5]]), key


def test_pretrained_bioloid_continues_with_one_arm(tmp_path: Path):
    # Experiment 3: an 18-servo brain, then the left arm comes off (15 servos).
    a, b = tmp_path / "two", tmp_path / "one"
    p = _cli("train", "--fast", "--iterations", "40", "--no-progress", "--no-plots", "--out", str(a))
    assert p.returncode == 0, p.stderr
    p = _cli("train", "--fast", "--iterations", "20", "--no-progress", "--no-plots", "--remove-arm", "left",
             "--brain", str(a), "--out", str(b))
    assert p.returncode == 0, p.stderr
    assert "dropped the hyperSOM columns of l_shoulder_pitch, l_shoulder_roll, l_elbow" in p.stderr
    (_, two), (header, one) = _load_agent(a), _load_agent(b)
    assert one.config.dim_x == 15 and header["robot"]["dim_x"] == 15 and one.iteration == 60
    assert two.config.dim_x == 18 and one.visits.sum() > two.visits.sum()  # it went on learning
    # G6's recorded postures (the default learner keeps them) lose the same columns
    cols = [i for i in range(18) if i not in (1, 3, 5)]  # l_shoulder_pitch, l_shoulder_roll, l_elbow
    kept = [k for k, n in two.landings.count.items() if one.landings.count.get(k) == n]
    assert kept and all(np.array_equal(one.landings.x[k], two.landings.x[k][cols]) for k in kept)


def test_fast_failure_histogram_matches_the_brains():
    from brain.metrics import failure_histogram
    from lab.train import RunRecorder

    agent = Agent(AgentConfig(grid="7x7", ra=2, dim_x=3))
    rec = RunRecorder(Path("."), agent, 0, [])
    rng = np.random.default_rng(0)
    edges = np.linspace(0, 1, 11)
    for masses in (np.zeros(agent.space.n), rng.exponential(5.0, agent.space.n),
                   (0.6 / edges[1:] - 0.6) / 0.2):  # masses whose p_fail fall exactly on the bin edges
        agent.som.m = np.resize(masses, agent.space.n)
        assert rec.metrics()["p_fail_hist"] == failure_histogram(agent.p_fail())
        assert rec.metrics()["mean_p_fail"] == agent.metrics()["mean_p_fail"]


def test_snapshot_points():
    assert snapshot_points(2000) == [500, 1000, 1500, 2000]
    assert snapshot_points(3) == [1, 2, 3]


def test_bench_sim_compares_the_loop_with_bare_physics(capsys: pytest.CaptureFixture):
    assert cli_main(["bench", "sim", "--json", "--iterations", "15"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["iterations"] == 15 and d["moves"] == 14 and d["steps_per_iteration"] == 400
    assert d["raw_steps_per_s"] > 0 and d["iterations_per_s"] > 0 and d["divergences"] == 0
    # The loop contains the very same physics, so it cannot beat it by more than timing noise;
    # CPU time, because other processes on a shared machine skew wall-clock ratios either way.
    assert 0.05 < d["ratio_cpu"] < 1.5 and d["ratio"] > 0
    assert d["ratio"] == pytest.approx(d["moves"] * 400 / d["loop_s"] / d["raw_steps_per_s"])
