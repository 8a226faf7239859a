"""curiosom evaluate: go-to tests on a short real Bioloid run, judged by the simulator's ground truth."""
from __future__ import annotations

import json
import subprocess
from dataclasses import replace
import sys
from pathlib import Path

import numpy as np
import pytest

from brain import Agent, AgentConfig
from hardware.sim import POSTURES, classify_posture
from lab import evaluate as ev
from server.cli import main as cli_main

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bioloid_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # the thesis learner: these tests pin the thesis's go-to and each go-to flag on top of it
    out = tmp_path_factory.mktemp("eval") / "run"
    assert cli_main(["train", "--fast", "--iterations", "120", "--seed", "2", "--no-progress", "--no-plots",
                     "--learner", "thesis", "--out", str(out)]) == 0
    return out


def test_an_extended_brain_is_evaluated_with_its_own_go_to(tmp_path: Path):
    """The default learner (extended) keeps G1 + G3 in its config, and evaluate plays its go-to
    with them unless told otherwise; a thesis brain's go-to has neither."""
    out = tmp_path / "ext"
    assert cli_main(["train", "--fast", "--iterations", "60", "--seed", "2", "--no-progress", "--no-plots",
                     "--out", str(out)]) == 0
    ext = ev.evaluate_run(out, trials=1, seed=4, max_steps=2)
    assert (ext["goto_widen"], ext["goto_adapt"], ext["goto_retry"]) == (True, True, False)
    thesis = tmp_path / "thesis"
    assert cli_main(["train", "--fast", "--iterations", "60", "--seed", "2", "--no-progress", "--no-plots",
                     "--learner", "thesis", "--out", str(thesis)]) == 0
    th = ev.evaluate_run(thesis, trials=1, seed=4, max_steps=2)
    assert (th["goto_widen"], th["goto_adapt"]) == (False, False)


def _evaluate_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "server.cli", "evaluate", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_evaluate_json_comes_from_ground_truth(bioloid_run: Path):
    p = _evaluate_cli(str(bioloid_run), "--trials", "2", "--max-steps", "4", "--seed", "1", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["iteration"] == 120 and d["grid"] == "5x5" and d["trials"] == 2 and d["max_steps"] == 4
    names = ["back->right", "right->back", "back->left", "left->back", "back->belly", "belly->back",
             "roll cw", "roll ccw", "back->sitting"]
    assert list(d["directions"]) == names  # no standing test without a g3 layer
    for name, s in d["directions"].items():
        recs = [r for r in d["records"] if r.get("direction") == name]
        assert s["trials"] == len(recs) and s["successes"] == sum(r["success"] for r in recs)
        assert s["rate"] is None if not recs else 0.0 <= s["rate"] <= 1.0
    for name in ("back->right", "back->left", "back->belly", "roll cw", "roll ccw", "back->sitting"):
        assert d["directions"][name]["trials"] == 2  # always tested from the back
    for r in d["records"]:
        assert r["brain_unchanged"] is True  # the brain was frozen
        if r["direction"].startswith("roll"):
            assert r["success"] == (all(leg["success"] for leg in r["legs"]) and len(r["legs"]) == 4
                                    and not r["sat_up"])
            continue
        assert r["final_posture"] in POSTURES and len(r["postures"]) == r["moves"] + 1 <= 5
        assert classify_posture(r["final_truth"]) == r["final_posture"]  # judged from the true pose
        assert r["success"] == (r["final_posture"] == r["to"])
        if r["direction"].endswith("->back"):
            assert r["from"] == r["direction"].split("->")[0]  # only counted once it got there
            assert r["setup"] in ("goto", "script", "goto retry")
    assert d["table"] == ev.table_cells(d["directions"], 0.5)
    p = _evaluate_cli(str(bioloid_run), "--trials", "1", "--max-steps", "2")
    assert p.returncode == 0, p.stderr
    assert "| back ↔ right side |" in p.stdout and "| back → sitting |" in p.stdout


def test_one_reused_body_gives_the_records_of_a_fresh_body_per_trial(bioloid_run: Path):
    fresh = ev.evaluate_run(bioloid_run, trials=2, seed=3, max_steps=3, reuse_robot=False)
    reused = ev.evaluate_run(bioloid_run, trials=2, seed=3, max_steps=3, reuse_robot=True)
    assert reused["records"] == fresh["records"]
    assert any(r.get("moves") for r in fresh["records"])  # the bodies did move


class _Blind:
    """A SimRobot whose ground truth says "other" after the first move: nothing can succeed."""

    def __init__(self, robot):
        self.robot, self.info, self.moved = robot, robot.info, False

    def __getattr__(self, name):  # specs etc. for the scripted set-up
        return getattr(self.robot, name)

    async def connect(self):
        await self.robot.connect()

    async def close(self):
        await self.robot.close()

    async def move(self, x, t):
        self.moved = True
        return await self.robot.move(x, t)

    async def hold(self):
        await self.robot.hold()

    async def rest(self, t):
        await self.robot.rest(t)

    async def observe(self):
        obs = await self.robot.observe()
        if self.moved:
            obs.extra["posture"] = "other"
        return obs


def test_success_is_decided_by_ground_truth_not_the_agents_state(bioloid_run: Path, monkeypatch):
    real = ev.Run.robot
    monkeypatch.setattr(ev.Run, "robot", lambda self, seed: _Blind(real(self, seed)))
    d = ev.evaluate_run(bioloid_run, trials=1, seed=0, max_steps=3)
    assert all(r["final_posture"] == "other" for r in d["records"] if "final_posture" in r)
    assert all(s["successes"] == 0 for s in d["directions"].values())
    assert set(d["table"].values()) == {"-"}


def test_named_targets():
    a = Agent(AgentConfig(grid="5x5", dim_x=4))
    k = {n: [int(v) for v in a.space.k[ev.target_state(a, n)]] for n in ("back", "belly", "left", "right", "sitting")}
    assert k == {"back": [3, 1], "belly": [3, 5], "left": [1, 3], "right": [5, 3], "sitting": [3, 3]}
    with pytest.raises(ValueError):
        ev.target_state(a, "standing")
    b = Agent(AgentConfig(grid="5x5x3", dim_x=4))
    stand, sit = ev.target_state(b, "standing"), ev.target_state(b, "sitting")
    assert b.space.k[stand].tolist() == [3, 3, 3] and b.space.k[sit][:2].tolist() == [3, 3]
    assert b.space.k[sit][2] != 3
    b.som.m[b.space.index_of_k([1, 3, 2])] = 5.0  # the best known layer of the left-side cell
    assert b.space.k[ev.target_state(b, "left")].tolist() == [1, 3, 2]
    assert "standing" in ev.tests_for(b) and "standing" not in ev.tests_for(a)


def test_a_named_tilt_on_a_cell_edge_aims_at_the_best_known_cell_with_edges():
    """5x5's sides, (+-0.98, 0.2), lie on the edge gy = 0.2 of two cells: without ``edges`` the tie
    falls to the first index, with it the cell of more mass wins; back, belly and sitting are
    not near an edge, so a heavier neighbour never moves them; equal masses keep the tilt's cell."""
    a = Agent(AgentConfig(grid="5x5", dim_x=4))
    right, left = ev.target_state(a, "right"), ev.target_state(a, "left")
    assert (right, left) == (14, 10)
    assert {n: ev.target_state(a, n, edges=True) for n in ("right", "left")} == {"right": 14, "left": 10}
    a.som.m[19], a.som.m[15] = 3.0, 0.5
    a.som.m[10] = 1.0
    assert ev.target_state(a, "right") == 14 and ev.target_state(a, "right", edges=True) == 19
    assert ev.target_state(a, "left", edges=True) == 10  # 10 is the better known of 10 and 15
    a.som.m[[1, 3, 7, 17, 21, 23]] = 50.0  # the cells beside back, sitting and belly
    assert [ev.target_state(a, n, edges=True) for n in ("back", "sitting", "belly")] == [2, 12, 22]
    assert ev.edge_tilts(np.array([0.98, 0.2]))[0].tolist() == [0.98, 0.2] and len(ev.edge_tilts(np.zeros(2))) == 5
    b = Agent(AgentConfig(grid="5x5x3", dim_x=4))  # on a g3 grid, over the layers of both cells
    b.som.m[b.space.index_of_k([5, 4, 1])] = 2.0
    assert b.space.k[ev.target_state(b, "right")].tolist()[:2] == [5, 3]
    assert b.space.k[ev.target_state(b, "right", edges=True)].tolist() == [5, 4, 1]
    assert ev.target_state(b, "standing", edges=True) == ev.target_state(b, "standing")


def test_goto_edge_is_an_evaluation_setting_not_a_brain_field(bioloid_run: Path):
    """eval_goto "edge" / --goto-edge reaches target_state, and the brain's config is untouched;
    the result says which targets it used."""
    assert ev.goto_overrides(["edge", "widen"]) == {"target_edges": True, "goto_widen": True}
    plain = ev.evaluate_run(bioloid_run, trials=1, seed=3, max_steps=1)
    agent = ev.load_run(bioloid_run).agent([0])
    want = {n: ev.target_state(agent, n, edges=True) for n in ("right", "left")}
    assert want != {"right": 14, "left": 10}  # this brain knows the other cells better, so the option shows
    d = ev.evaluate_run(bioloid_run, trials=1, seed=3, max_steps=1, goto={"target_edges": True})
    assert d["target_edges"] is True and plain["target_edges"] is False and "target_edges" not in vars(agent.config)
    assert {n: d["targets"][n] for n in want} == want
    assert {n: plain["targets"][n] for n in want} == {"right": 14, "left": 10}
    aimed = {r["to"]: r["target_state"] for r in d["records"] if r.get("to") in want}
    assert aimed == want
    p = _evaluate_cli(str(bioloid_run), "--trials", "1", "--max-steps", "1", "--goto-edge", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["targets"] == d["targets"]


def test_table_cells_follow_the_thesis_notation():
    def d(rate):
        return {"rate": rate, "trials": 4, "successes": 0}

    dirs = {"back->right": d(1.0), "right->back": d(0.75), "back->left": d(0.75), "left->back": d(0.25),
            "back->belly": d(0.0), "belly->back": d(0.5), "roll cw": d(0.0), "roll ccw": d(0.5),
            "back->sitting": d(0.25)}
    assert ev.table_cells(dirs, 0.5) == {"back<->right": "yes", "back<->left": "->", "back<->belly": "<-",
                                         "rotate cw<->ccw": "ccw", "back->sitting": "-"}
    dirs["right->back"] = {"rate": None, "trials": 0, "successes": 0}
    assert ev.table_cells(dirs, 0.5)["back<->right"] == "->"  # never got there: not shown to work
    mean = ev.mean_directions([{"directions": {"x": d(1.0)}}, {"directions": {"x": d(0.0)}},
                               {"directions": {"x": {"rate": None, "trials": 0, "successes": 0}}}])
    assert mean["x"]["rate"] == 0.5 and mean["x"]["runs"] == 2


def _one_line_error(capsys: pytest.CaptureFixture, *args: str) -> str:
    """``curiosom evaluate ARGS`` exits 2 with one error line; that line."""
    assert cli_main(["evaluate", *args]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("curiosom: error:"), lines
    return lines[0]


def test_bad_input_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture):
    def one_line(*args: str) -> str:
        return _one_line_error(capsys, *args)

    assert "not found" in one_line(str(tmp_path / "missing"))
    assert "--trials" in one_line(str(tmp_path), "--trials", "0")
    assert "--max-steps" in one_line(str(tmp_path), "--max-steps", "0")
    (tmp_path / "brain.npz").write_bytes(b"junk")
    assert "not a readable checkpoint" in one_line(str(tmp_path))


def test_goto_exact_sends_the_node_postures_themselves(bioloid_run: Path, monkeypatch):
    """--goto-exact (goto_explore=False): each go-to move is x_i itself, with no GetTarget noise;
    by default the brain's own GetTarget samples are sent."""
    sent: dict[bool, list[tuple[np.ndarray, np.ndarray]]] = {True: [], False: []}
    real = Agent.step

    def spy(self, x, g):
        res = real(self, x, g)
        if res.mode == "goto" and not res.settle:
            sent[self.config.goto_explore].append((res.x_target, np.clip(self.som.x[res.next_goal], -1, 1)))
        return res

    monkeypatch.setattr(Agent, "step", spy)
    exact = ev.evaluate_run(bioloid_run, trials=1, seed=4, max_steps=3, goto={"goto_explore": False})
    noisy = ev.evaluate_run(bioloid_run, trials=1, seed=4, max_steps=3)
    assert exact["goto_explore"] is False and noisy["goto_explore"] is True
    assert sent[False] and all(np.array_equal(x, node) for x, node in sent[False])
    assert sent[True] and not all(np.array_equal(x, node) for x, node in sent[True])
    p = _evaluate_cli(str(bioloid_run), "--trials", "1", "--max-steps", "2", "--goto-exact", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["goto_explore"] is False
    p = _evaluate_cli(str(bioloid_run), "--trials", "1", "--max-steps", "2", "--goto-widen", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["goto_widen"] is True and d["goto_explore"] is True
    p = _evaluate_cli(str(bioloid_run), "--trials", "1", "--max-steps", "2", "--goto-retry", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["goto_retry"] is True and d["goto_widen"] is False
    p = _evaluate_cli(str(bioloid_run), "--trials", "1", "--max-steps", "2", "--goto-adapt", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert d["goto_adapt"] is True and d["goto_retry"] is False and d["goto_adapt_weight"] == 1.0
    p = _evaluate_cli(str(bioloid_run), "--trials", "1", "--max-steps", "2", "--goto-adapt", "--goto-adapt-weight",
                      "3", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["goto_adapt_weight"] == 3.0
    for bad in ("0", "nan"):
        p = _evaluate_cli(str(bioloid_run), "--goto-adapt", "--goto-adapt-weight", bad)
        assert p.returncode == 2 and "--goto-adapt-weight must be a finite number > 0" in p.stderr
    # a weight without G3 (this brain is the thesis's) is one line naming it
    p = _evaluate_cli(str(bioloid_run), "--trials", "1", "--goto-adapt-weight", "3")
    assert p.returncode == 2 and "goto_adapt_weight must be 1.0 without goto_adapt" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    # G4 on a brain that recorded no failure outcomes (this one) is one line naming the record
    p = _evaluate_cli(str(bioloid_run), "--trials", "1", "--goto-full")
    assert p.returncode == 2 and "goto_full must be False without record_outcomes" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert ev.goto_overrides(["widen", "full"]) == {"goto_widen": True, "goto_full": True}
    assert ev.goto_overrides(["widen", "adapt", "adapt-weight=10"]) == {"goto_widen": True, "goto_adapt": True,
                                                                       "goto_adapt_weight": 10.0}
    assert [ev.goto_item(n) for n in ("adapt-weight=x", "adapt-weight=-1", "adapt-weight=inf", 3)] == [None] * 4
    with pytest.raises(ev.CliError, match="not a go-to setting: lam"):
        ev.evaluate_run(bioloid_run, trials=1, goto={"lam": 0.5})


def test_each_go_to_keeps_what_the_brain_believed_before_its_first_move(bioloid_run: Path, monkeypatch):
    """p_reach is the brain's own reach_probability of the state the go-to starts from, and
    "believed" is its reachable flag; summarize counts failures by that belief."""
    seen: list[tuple[float, bool]] = []
    real = Agent.step

    def spy(self, x, g):
        first = self.goto_state is not None and self.goto_state["steps"] == 0 and self.pending is None
        res = real(self, x, g)
        if first:  # recompute independently from the brain the go-to was started on
            reach = self.planner.reach_probability(res.goto["target"], self._goto_q if self._goto_q is not None
                                                   else self.planner.goto_values(res.goto["target"])[1],
                                                   horizon=res.goto["max_steps"])
            p = float(reach[res.state])
            seen.append((p, bool(self.visits[res.goto["target"]] > 0 and p >= self.config.goto_min_p)))
        return res

    monkeypatch.setattr(Agent, "step", spy)
    real_agent = ev.Run.agent

    def lenient(self, seed):  # this young brain believes in no route at the default goto_min_p 0.25
        agent = real_agent(self, seed)
        agent.config = replace(agent.config, goto_min_p=0.1)
        return agent

    monkeypatch.setattr(ev.Run, "agent", lenient)
    d = ev.evaluate_run(bioloid_run, trials=2, seed=3, max_steps=3)
    starts = [r for r in d["records"] if "legs" not in r]
    legs = [leg for r in d["records"] if "legs" in r for leg in r["legs"]]
    # the go-tos in the order they ran: a roll's legs run where the roll's record stands
    ordered = [x for r in d["records"] for x in (r["legs"] if "legs" in r else [r])]
    assert len(ordered) == len(starts) + len(legs) == len(seen)
    assert [(x["p_reach"], x["believed"]) for x in ordered] == seen
    assert any(b for _, b in seen) and not all(b for _, b in seen)  # both kinds occur on this brain
    for name, s in d["directions"].items():
        recs = [r for r in d["records"] if r.get("direction") == name]
        bel = [all(leg["believed"] for leg in r["legs"]) if "legs" in r else r["believed"] for r in recs]
        assert s["believed"] == sum(bel)
        assert s["failed_believed"] == sum(b and not r["success"] for r, b in zip(recs, bel))
    old = [{k: v for k, v in r.items() if k not in ("p_reach", "believed")} for r in starts]
    assert "believed" not in ev.summarize(old, ["back->right"])["back->right"]  # records from before: no claim


def test_summarize_counts_the_failures_that_got_to_the_goal_posture_and_left_it():
    """A failed go-to whose body was in the goal posture after some move (ground truth) counts as
    having left it; one that only started there, or never got there, does not; a roll makes no claim."""
    base = {"direction": "back->right", "to": "right", "moves": 3}
    recs = [
        {**base, "success": True, "postures": ["back", "right", "back", "right"]},
        {**base, "success": False, "postures": ["back", "right", "back", "back"]},  # got there, left
        {**base, "success": False, "postures": ["back", "back", "left", "back"]},  # never there
        {**base, "success": False, "postures": ["back", "back", "right", "other"]},  # got there, left
    ]
    s = ev.summarize(recs, ["back->right"])["back->right"]
    assert s["trials"] == 4 and s["successes"] == 1 and s["failed_left_goal"] == 2
    assert [ev.left_goal(r) for r in recs] == [False, True, False, True]
    start_only = {**base, "success": False, "postures": ["right", "back"]}
    assert ev.left_goal(start_only) is False  # the start is not a move
    roll = {"direction": "roll cw", "to": "back", "success": False, "legs": [], "postures": ["back"]}
    assert ev.left_goal(roll) is None and "failed_left_goal" not in ev.summarize([roll], ["roll cw"])["roll cw"]
    old = [{k: v for k, v in r.items() if k != "postures"} for r in recs]  # records from before: no claim
    assert "failed_left_goal" not in ev.summarize(old, ["back->right"])["back->right"]


def test_trace_plays_the_trial_the_evaluation_played(bioloid_run: Path, capsys: pytest.CaptureFixture):
    """--trace right:1 is trial 1 of "right" as evaluate_run plays it (same seeds, same moves), and
    each traced row's landing is the ground truth the record kept."""
    d = ev.evaluate_run(bioloid_run, trials=2, seed=1, max_steps=4)
    want = [r for r in d["records"] if r["test"] == "right" and r["trial"] == 1]
    t = ev.trace_run(bioloid_run, "right", 1, seed=1, max_steps=4)
    assert t["records"] == want
    goto_legs = [leg for leg in t["legs"] if "script" not in leg]
    for rec in want:  # the counted go-tos are legs of the trace, with the postures the record saw
        leg = next(leg for leg in goto_legs if leg["to"] == rec["to"] and leg["from"] == rec["from"]
                   and [rec["from"], *(r["posture"] for r in leg["moves"])] == rec["postures"])
        assert len(leg["moves"]) == rec["moves"] and leg["target_state"] == rec["target_state"]
        # the plan before the first move starts where the first move did, chained to the target
        if leg["plan"]:
            assert leg["plan"][0][0] == leg["moves"][0]["state"]
            assert all(a[1] == b[0] for a, b in zip(leg["plan"], leg["plan"][1:]))
        assert rec["steps"] == [[r["state"], r["goal"], r["sent"], r["landed"]] for r in leg["moves"]]
        for row in leg["moves"]:
            assert row["sent"] == "node" and row["m_edge"] is None  # a thesis brain has no edges
            assert row["radius"] == pytest.approx(1.0 / (1.0 + row["m_goal"]))
            assert row["p_sa"] is None or 0.0 <= row["p_sa"] <= 1.0
    assert sum(len(leg["moves"]) for leg in goto_legs) >= sum(r["moves"] for r in want)
    assert cli_main(["evaluate", str(bioloid_run), "--trace", "cw", "--max-steps", "2", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "| move | state | goal | sent | P_SA |" in out and "roll cw: " in out
    assert "plan before the first move, if every attempt succeeds: " in out


def test_trace_row_names_the_edge_posture_and_its_radius():
    a = Agent(AgentConfig(dim_x=4, edge_postures=True, edge_use="goto"))
    e = a.space.edge(2, 3)
    a.edges.m[e], a.som.m[3] = 5.0, 1.0
    res = type("Res", (), {"state": 2, "next_goal": 3})()
    a._target(2, 3, goto=True)
    row = ev.trace_row(a, res)
    assert row["sent"] == "edge" and row["m_edge"] == 5.0 and row["radius"] == pytest.approx(1 / 6)
    a.edges.m[e] = 0.5  # below edge_threshold 1: the node's posture and radius
    a._target(2, 3, goto=True)
    row = ev.trace_row(a, res)
    assert row["sent"] == "node" and row["m_goal"] == 1.0 and row["radius"] == pytest.approx(0.5)
    a.config = replace(a.config, goto_explore=False)
    assert ev.trace_row(a, res)["radius"] is None  # the posture itself is sent
    a.pending_kind = "settle"  # L1's second step: a move to x_B, no attempt
    row = ev.trace_row(a, type("Res", (), {"state": 3, "next_goal": 3})())
    assert row["sent"] == "settle" and row["p_sa"] is None and row["radius"] is None


def test_trace_bad_input_exits_2_with_one_line(bioloid_run: Path, capsys: pytest.CaptureFixture):
    def one_line(*args: str) -> str:
        return _one_line_error(capsys, *args)

    assert "no test 'standing'" in one_line(str(bioloid_run), "--trace", "standing")
    assert "TEST:TRIAL" in one_line(str(bioloid_run), "--trace", "right:x")
    assert "one run, got 2" in one_line(str(bioloid_run), str(bioloid_run), "--trace", "right")
