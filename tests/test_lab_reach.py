"""curiosom reach: the body's one-move reachability, on real MuJoCo physics, judged by ground truth."""
from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hardware.sim import SimRobot
from lab import reach
from lab.stats import wilson

ROOT = Path(__file__).resolve().parent.parent
TINY = reach.ReachConfig(samples=10, starts=4, keep=2, rounds=2)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "server.cli", "reach", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)


async def _send(robot: SimRobot, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    await robot.move(x, 1.0)
    await robot.hold()
    await robot.rest(1.0)
    o = await robot.observe()
    return o.joints, o.tilt, str(o.extra["posture"])


def test_restore_replays_a_move_bit_for_bit():
    async def go():
        robot = SimRobot(seed=3)
        await robot.connect()
        rng = np.random.default_rng(1)
        await _send(robot, rng.uniform(-1, 1, 18))
        snap = robot.snapshot()
        x = rng.uniform(-1, 1, 18)
        first = await _send(robot, x)
        again_on = await _send(robot, x)  # the same posture from where the first move left it
        robot.restore(snap)
        replay = await _send(robot, x)
        await robot.close()
        return first, again_on, replay

    first, again_on, replay = asyncio.run(go())
    assert np.array_equal(first[0], replay[0]) and np.array_equal(first[1], replay[1]) and first[2] == replay[2]
    assert not np.array_equal(first[1], again_on[1])  # without the restore the sensor stream differs


def test_a_seed_is_consistent_and_its_postures_replay():
    res = reach.reach_seed(0, reach.ReachConfig(samples=12, starts=4, keep=2, rounds=2, from_postures=("right", "back")))
    for a in ("back", "right"):
        assert sum(res["survey"][a].values()) == 12
        assert set(res["best"][a]) == set(reach.TARGETS) - {a}
        for b, r in res["best"][a].items():
            assert 0 <= r["held_out"] <= r["n_held_out"] == 2 and 0 <= r["search"] <= r["n_search"] == 2
            assert r["found"] == (r["x"] is not None)
    for a, row in res["mean_hits"].items():  # the hits' mean is judged for every move the survey made
        assert {b: r["hits"] for b, r in row.items()} == {b: n for b, n in res["survey"][a].items()
                                                           if n and b in reach.TARGETS and b != a}
        assert all(0 <= r["held_out"] <= r["n_held_out"] == 2 for r in row.values())
    # The shared posture of "left" was searched on the starts of both, and judged on each.
    assert set(res["shared"]["left"]["n_held_out"]) == {"back", "right"}

    async def rejudge(b: str) -> int:  # the right side's starts made again (they come first), the stored posture
        body = reach.Body(0, reach.ReachConfig(samples=12, starts=4, keep=2, rounds=2))
        starts, _ = await body.starts("right", 4, np.random.default_rng([0, 0x7EAC]))
        k = await body.score(np.asarray(res["best"]["right"][b]["x"]), starts[2:], b)
        await body.robot.close()
        return k

    found = [b for b, r in res["best"]["right"].items() if r["found"]]
    assert "back" in found  # most random postures drop the body from its side onto its back
    assert [asyncio.run(rejudge(b)) for b in found] == [res["best"]["right"][b]["held_out"] for b in found]


def _seed(held: dict, shared_held: int) -> dict:
    best = {"back": {b: {"found": b in held, "held_out": held.get(b, 0), "n_held_out": 4, "search": 0, "n_search": 4,
                         "x": None} for b in reach.TARGETS if b != "back"}}
    return {"survey": {"back": {"back": 6, "right": 3, "sitting": 1}}, "best": best,
            "shared": {"right": {"held_out": {"back": shared_held}, "n_held_out": {"back": 4}}}}


def test_summary_pools_seeds_with_wilson_intervals():
    rows = {(r["from"], r["to"]): r for r in reach.summarize([_seed({"right": 4}, 1), _seed({"right": 1}, 3)])}
    r = rows[("back", "right")]
    assert (r["survey_hits"], r["surveyed"], r["held_out"], r["n_held_out"]) == (6, 20, 5, 8)
    assert r["per_seed"] == ["4/4", "1/4"] and r["seeds_all"] == 1 and r["test"]
    assert r["ci"] == pytest.approx(list(wilson(5, 8)))
    assert (r["shared_held_out"], r["n_shared"]) == (4, 8)
    assert rows[("back", "belly")]["per_seed"] == ["none", "none"] and "shared_rate" not in rows[("back", "belly")]
    assert list(rows)[:2] == [("back", "right"), ("back", "left")]  # the go-to tests' moves first


def test_learner_moves_count_ground_truth_transitions(tmp_path: Path):
    run = tmp_path / "cells" / "thesis" / "seed-0"
    run.mkdir(parents=True)
    postures = ["back", "back", "right", "belly", "left", "back"]
    run.joinpath("metrics.jsonl").write_text("".join(json.dumps({"iteration": i, "posture": p}) + "\n"
                                                     for i, p in enumerate(postures)))
    got = reach.learner_moves([tmp_path / "cells"])
    assert got["moves"] == {"back": {"back": 1, "right": 1}, "right": {"belly": 1}, "belly": {"left": 1},
                            "left": {"back": 1}}
    run.joinpath("metrics.jsonl").write_text('{"iteration": 1}\n')
    with pytest.raises(reach.CliError, match="without 'posture'"):
        reach.learner_moves([tmp_path / "cells"])
    with pytest.raises(reach.CliError, match="no metrics.jsonl"):
        reach.learner_moves([tmp_path / "cells" / "thesis" / "nothing"])


@pytest.mark.parametrize("args, words", [
    (["--samples", "-1"], "samples must be >= 0"),
    (["--starts", "1"], "starts must be >= 2"),
    (["--sigma", "nan"], "sigma must be a number > 0"),
    (["--from", "back,head"], "--from must be some of"),
    (["--seeds", "5-2"], "the end is below the start"),
    (["--jobs", "0"], "--jobs must be >= 1"),
    (["--settle", "gentle"], "--settle must be one of uniform, near"),
    (["--brains", "/nonexistent/run"], "run not found"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path: Path, args: list[str], words: str):
    out = tmp_path / "out"
    p = _cli("--out", str(out), *args)
    assert p.returncode == 2 and words in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert not out.exists()


def test_the_command_writes_report_plot_and_refuses_to_overwrite(tmp_path: Path):
    out = tmp_path / "reach"
    p = _cli("--out", str(out), "--seeds", "0", "--samples", "6", "--starts", "2", "--keep", "1", "--rounds", "1",
             "--from", "back,right", "--no-progress", "--json")
    assert p.returncode == 0, p.stderr
    rows = json.loads(p.stdout)["rows"]
    assert [(r["from"], r["to"]) for r in rows][:3] == [("back", "right"), ("right", "back"), ("back", "left")]
    saved = json.loads((out / "reach.json").read_text())
    assert saved["rows"] == rows and saved["config"]["samples"] == 6
    md = (out / "report.md").read_text()
    assert "| back → right | yes |" in md and "reach.png" in md
    assert (out / "reach.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    before = (out / "reach.json").read_bytes()
    p = _cli("--out", str(out), "--seeds", "0", "--samples", "6", "--starts", "2", "--from", "back")
    assert p.returncode == 2 and "exists" in p.stderr
    assert (out / "reach.json").read_bytes() == before


def _train(out: Path, *extra: str) -> None:
    p = subprocess.run([sys.executable, "-m", "server.cli", "train", "--fast", "--iterations", "30", "--seed", "1",
                        "--no-progress", "--no-plots", "--out", str(out), *extra], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr


def test_brains_node_postures_are_judged_from_held_out_starts(tmp_path: Path):
    run = tmp_path / "run"
    _train(run)
    [b] = reach.brain_postures([run])
    assert set(b["x"]) == set(reach.TARGETS) and all(len(v) == 18 for v in b["x"].values())
    cfg = reach.ReachConfig(samples=4, starts=4, keep=1, rounds=0, from_postures=("right", "back"), settle="near")
    res = reach.reach_seed(0, cfg, [b["x"], b["x"]])
    assert res["brains"][0] == res["brains"][1]  # the same postures from the same starts: the same counts
    rows = {(r["from"], r["to"]): r for r in reach.summarize([res])}
    assert rows[("right", "back")]["n_brains"] == 2 * 2  # 2 brains x 2 held-out starts

    async def rejudge() -> int:
        body = reach.Body(0, cfg)
        starts, _ = await body.starts("right", 4, np.random.default_rng([0, 0x7EAC]))
        k = await body.score(np.asarray(b["x"]["back"]), starts[2:], "back")
        await body.robot.close()
        return k

    assert asyncio.run(rejudge()) == res["brains"][0]["right"]["back"]


def test_a_one_armed_brain_is_refused(tmp_path: Path):
    run = tmp_path / "one-arm"
    _train(run, "--remove-arm", "left")
    p = _cli("--out", str(tmp_path / "out"), "--brains", str(run))
    assert p.returncode == 2 and "two-armed Bioloid" in p.stderr, p.stderr
    assert not (tmp_path / "out").exists()
