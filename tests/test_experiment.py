"""curiosom experiment / report: real MuJoCo cells in forked processes, real local Ray, real files.

Sizes are tiny (a few iterations, one go-to step per trial) so the whole module stays fast; the
numbers are not the point here, their bookkeeping is.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import lab.experiment as ex
from lab.experiment import builtin_names, load_spec, run_experiment, scaled
from server.cli import main as cli_main
from server.persistence import read_checkpoint

ROOT = Path(__file__).resolve().parent.parent

TINY = """
name = "tiny"
seeds = "0-1"
trials = 1
trials_intermediate = 1
eval_max_steps = 1

[[setting]]
name = "ref"
grid = "5x5"
iterations = 8
eval_at = [4, 8]

[[setting]]
name = "pt"
continue = "ref"
remove-arm = "left"
iterations = 4
eval_at = [0, 4]
regain = ["back->left"]
"""


TWO = '[[setting]]\nname = "a"\n[[setting]]\nname = "b"\nchooser = "ra"\n'


def _toml(tmp: Path, text: str = TINY, name: str = "tiny.toml") -> Path:
    p = tmp / name
    p.write_text(text)
    return p


def _run(spec_file: Path, out: Path, **kw) -> dict:
    exp = load_spec(str(spec_file))
    return run_experiment(exp, out, progress=False, **kw)


def _numbers(out: Path) -> dict:
    """Everything a cell computed, without wall times, hosts and temporary paths."""
    got = {}
    for cell in sorted(out.glob("cells/*/seed-*")):
        res = json.loads((cell / "cell.json").read_text())
        assert res["status"] == "ok", res.get("error")
        for k in ("times", "host", "pid"):
            res.pop(k, None)
        for k in ("seconds", "iterations_per_s"):
            res.get("summary", {}).pop(k, None)
        for ev in res.get("evals", {}).values():
            ev.pop("seconds"), ev.pop("mj_step_s")
        arrays = {}
        for ck in sorted(cell.glob("checkpoints/*.npz")) + [cell / "brain.npz"]:
            _, arr = read_checkpoint(ck)
            arrays[str(ck.relative_to(cell))] = {k: np.asarray(v).tolist() for k, v in arr.items()}
        got[str(cell.relative_to(out))] = {
            "result": res, "arrays": arrays,
            "files": {f.name: f.read_bytes() for f in sorted(cell.glob("*.json*")) if f.name.startswith(("metrics", "snapshots", "eval-"))}}
    return got


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("exp")
    spec = _toml(tmp)
    out = tmp / "jobs2"
    res = _run(spec, out, jobs=2)
    assert res["failed"] == []
    return spec, out


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("argv,needle", [
    (["experiment", "nosuch", "--out", "{out}"], "unknown experiment 'nosuch'"),
    (["experiment", "exp2", "--seeds", "5-2", "--out", "{out}"], "bad seed range '5-2'"),
    (["experiment", "exp2", "--seeds", "x", "--out", "{out}"], "bad seed range"),
    (["experiment", "exp2", "--jobs", "0", "--out", "{out}"], "--jobs must be >= 1"),
    (["experiment", "{bad_toml}", "--out", "{out}"], "malformed TOML"),
    (["experiment", "{bad_option}", "--out", "{out}"], "unrecognized arguments: --no-such-flag"),
    (["experiment", "{bad_choice}", "--out", "{out}"], "setting a: argument --chooser: invalid choice"),
    (["experiment", "{bad_grid}", "--out", "{out}"], "setting g:"),
    (["experiment", "{owned}", "--out", "{out}"], "set by the runner"),
    (["experiment", "{bad_continue}", "--out", "{out}"], "continues 'later'"),
    (["experiment", "{ev_unknown}", "--out", "{out}"], "evaluates 'nosuch', which is not a setting defined before"),
    (["experiment", "{ev_options}", "--out", "{out}"], "evaluates a's brains and so takes no grid"),
    (["experiment", "{ev_points}", "--out", "{out}"], "eval_at must be a list of a's evaluation points"),
    (["experiment", "{ev_goto}", "--out", "{out}"], "eval_goto must be a list of 'exact', 'widen'"),
    (["experiment", "{ev_weight}", "--out", "{out}"], "'adapt-weight=K' (K > 0), got ['adapt', 'adapt-weight=0']"),
    (["experiment", "{ev_top}", "--out", "{out}"], "evaluate belongs in a [[setting]] table"),
    (["experiment", "{dec_key}", "--out", "{out}"], "decision #1: unknown key(s) alpha"),
    (["experiment", "{dec_setting}", "--out", "{out}"], "decision #1: b = 'nosuch' is not a setting"),
    (["experiment", "{dec_p}", "--out", "{out}"], "decision #1: p must be a number in (0, 1), got 5"),
    (["experiment", "{dec_then}", "--out", "{out}"], "decision #1: then must say what follows"),
    (["experiment", "{dec_seeds}", "--out", "{out}"], "decision #1: seeds: bad seed range '9-2'"),
    (["experiment", "{dec_states}", "--out", "{out}"], "measure states-1000 needs two settings that train from scratch"),
    (["experiment", "exp2"], "--out DIR is required"),
    (["experiment", "exp2", "--settings", "AC+GB,nope", "--out", "{out}"], "--settings 'AC+GB,nope': no setting named nope"),
    (["experiment", "exp2", "--settings", ",", "--out", "{out}"], "names no setting"),
    (["report", "{out}"], "holds no experiment"),
])
def test_bad_input_is_one_line_exit_2_and_starts_nothing(tmp_path, capsys, argv, needle):
    files = {
        "bad_toml": _toml(tmp_path, "name = [", "bad.toml"),
        "bad_option": _toml(tmp_path, '[[setting]]\nname = "a"\nno-such-flag = true\n', "opt.toml"),
        "bad_choice": _toml(tmp_path, '[[setting]]\nname = "a"\nchooser = "greedy"\n', "choice.toml"),
        "bad_grid": _toml(tmp_path, '[[setting]]\nname = "g"\ngrid = "5y5"\n', "grid.toml"),
        "owned": _toml(tmp_path, '[[setting]]\nname = "o"\nseed = 3\n', "owned.toml"),
        "bad_continue": _toml(tmp_path, '[[setting]]\nname = "c"\ncontinue = "later"\n', "cont.toml"),
        "ev_unknown": _toml(tmp_path, '[[setting]]\nname = "e"\nevaluate = "nosuch"\n', "ev1.toml"),
        "ev_options": _toml(tmp_path, '[[setting]]\nname = "a"\n[[setting]]\nname = "e"\nevaluate = "a"\n'
                                      'grid = "5x5"\n', "ev2.toml"),
        "ev_points": _toml(tmp_path, '[[setting]]\nname = "a"\neval_at = [10]\niterations = 10\n[[setting]]\n'
                                     'name = "e"\nevaluate = "a"\neval_at = [5]\n', "ev3.toml"),
        "ev_top": _toml(tmp_path, 'evaluate = "a"\n[[setting]]\nname = "a"\n', "ev5.toml"),
        **{k: _toml(tmp_path, TWO + extra, f"{k}.toml") for k, extra in (
            ("dec_key", '[[decision]]\na = "a"\nb = "b"\nthen = "x"\nalpha = 0.1\n'),
            ("dec_setting", '[[decision]]\na = "a"\nb = "nosuch"\nthen = "x"\n'),
            ("dec_p", '[[decision]]\na = "a"\nb = "b"\np = 5\nthen = "x"\n'),
            ("dec_then", '[[decision]]\na = "a"\nb = "b"\n'),
            ("dec_seeds", '[[decision]]\na = "a"\nb = "b"\nthen = "x"\nseeds = "9-2"\n'),
            ("dec_states", '[[setting]]\nname = "c"\ncontinue = "a"\n[[decision]]\na = "c"\nb = "b"\n'
                           'measure = "states-1000"\nthen = "x"\n'))},
        "ev_goto": _toml(tmp_path, '[[setting]]\nname = "a"\n[[setting]]\nname = "e"\nevaluate = "a"\n'
                                   'eval_goto = ["fast"]\n', "ev4.toml"),
        "ev_weight": _toml(tmp_path, '[[setting]]\nname = "a"\n[[setting]]\nname = "e"\nevaluate = "a"\n'
                                     'eval_goto = ["adapt", "adapt-weight=0"]\n', "ev6.toml"),
    }
    out = tmp_path / "out"
    args = [a.format(out=out, **files) for a in argv]
    assert cli_main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("curiosom: error: ") and needle in err[0], err
    assert not out.exists()


def test_out_holding_another_experiment_is_refused(tiny_run, tmp_path, capsys):
    _, out = tiny_run
    before = sorted(p.name for p in out.iterdir())
    other = _toml(tmp_path, TINY.replace('name = "tiny"', 'name = "other"'), "other.toml")
    assert cli_main(["experiment", str(other), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds a different experiment" in err and len(err.strip().splitlines()) == 1
    assert cli_main(["experiment", str(tiny_run[0]), "--out", str(out)]) == 2
    assert "add --resume" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == before


def test_list_names_every_builtin(capsys):
    assert cli_main(["experiment", "--list"]) == 0
    text = capsys.readouterr().out
    for name in ("exp1", "exp2", "exp3", "exp4", "exp5", "unit"):
        assert name in builtin_names()
        assert text.count(f"{name} ") >= 1


def test_every_builtin_is_a_toml_file_whose_bodies_build():
    for name in builtin_names():
        exp = load_spec(name)
        assert Path(exp.source).suffix == ".toml"
        ex.check_bodies(exp)  # grid, model, r_a of every fresh setting build a real body and brain
    exp3 = load_spec("exp3")
    assert exp3.setting("PT").continue_from == "reference"
    assert exp3.setting("PT").eval_at == [0, 50, 100, 200, 400, 1000]
    assert load_spec("exp2").setting("AC+NGB").argv()[-1] == "--no-generalize"


# ----------------------------------------------------------------------------- cells
def test_cells_are_what_curiosom_train_writes_byte_for_byte(tiny_run, tmp_path):
    _, out = tiny_run
    ref = tmp_path / "ref"
    assert cli_main(["train", "--fast", "--no-progress", "--no-plots", "--grid", "5x5", "--seed", "1",
                     "--iterations", "8", "--out", str(ref)]) == 0
    cell = out / "cells/ref/seed-1"
    assert (cell / "metrics.jsonl").read_bytes() == (ref / "metrics.jsonl").read_bytes()
    assert (cell / "snapshots.json").read_bytes() == (ref / "snapshots.json").read_bytes()
    # the continued cell: train --brain on the reference cell's final brain, with the arm removed
    pt = tmp_path / "pt"
    assert cli_main(["train", "--fast", "--no-progress", "--no-plots", "--remove-arm", "left", "--seed", "1",
                     "--iterations", "4", "--brain", str(cell / "brain.npz"), "--out", str(pt)]) == 0
    assert (out / "cells/pt/seed-1/metrics.jsonl").read_bytes() == (pt / "metrics.jsonl").read_bytes()


def test_report_has_every_part(tiny_run):
    _, out = tiny_run
    assert cli_main(["report", str(out)]) == 0
    text = (out / "report.md").read_text()
    for part in ("## Provenance", "hardware/sim commit", "## Curves", "(Figure 5.5)", "## States visited",
                 "## Go-to tests", "### ref at iteration 8", "## Regain after the loss (pt)",
                 "## Comparisons between settings", "Mann–Whitney", "## Where the time goes"):
        assert part in text, part
    for png in ("curves.png", "p_fail.png", "regain-pt.png"):
        assert (out / png).stat().st_size > 1000
    data = json.loads((out / "results.json").read_text())
    # "seeds to see it": where the detectable difference, shrinking as 1/sqrt(n), meets the one seen
    assert "seeds to see it" in text
    planned = [c for c in data["comparisons"] if c.get("seeds_needed") is not None]
    assert planned
    for c in planned:
        k, n, diff = c["n"][0], c["seeds_needed"], abs(c["mean"][0] - c["mean"][1])
        assert c["n"][0] == c["n"][1] and n >= 2
        assert c["detectable"] * np.sqrt(k / n) <= diff + 1e-12
        assert n == 2 or c["detectable"] * np.sqrt(k / (n - 1)) > diff
        assert f"| {n:,} per setting |" in text or f"| {n:,} pairs |" in text
    # where learning spent its time, recounted here from the cells' own ground-truth postures
    assert "## Where learning spent its time" in text and "- pt vs ref, two most visited:" in text
    assert data["settings"]["ref"]["postures"]["seeds"] == 2
    assert data["settings"]["ref"]["postures"]["share"]["back"] == pytest.approx(np.mean([
        np.mean([json.loads(ln)["posture"] == "back" for ln in (out / f"cells/ref/seed-{s}/metrics.jsonl")
                 .read_text().splitlines()]) for s in (0, 1)]))
    assert data["settings"]["ref"]["states"]["8"] == [
        json.loads((out / f"cells/ref/seed-{s}/metrics.jsonl").read_text().splitlines()[7])["visited_states"]
        for s in (0, 1)]
    # where the postures lay on the grid: recounted from the metrics and the evaluation's own targets
    assert "## Where the postures lie on the grid" in text
    shares = []
    for s in (0, 1):
        rows = [json.loads(ln) for ln in (out / f"cells/ref/seed-{s}/metrics.jsonl").read_text().splitlines()]
        recs = json.loads((out / f"cells/ref/seed-{s}/eval-8.json").read_text())
        back = 2  # the evaluation's own target for back, as its records say where they have one
        assert all(r["target_state"] == back for r in recs if r.get("to") == "back")
        on_back = [r["state"] for r in rows if r["posture"] == "back"]
        shares.append(on_back.count(back) / len(on_back))
    grid = data["settings"]["ref"]["grid"]["back"]
    assert grid["seeds"] == 2 and grid["in_target"] == pytest.approx(np.mean(shares)) and grid["targets"] == [2]
    assert sum(v for _, v in grid["commonest"]) <= 1.0 + 1e-9
    # where the failed go-tos spent their moves: recounted from the records' steps
    moves, fails = 0, 0
    for s in (0, 1):
        recs = json.loads((out / f"cells/ref/seed-{s}/eval-8.json").read_text())
        failed = [r for r in recs if "direction" in r and not r["direction"].startswith("roll") and not r["success"]]
        fails += len(failed)
        moves += sum(len(r["steps"]) for r in failed)
        for r in failed:
            assert len(r["steps"]) == r["moves"] and [st[3] for st in r["steps"]][-1] == r["final_state"]
    fm = data["settings"]["ref"]["failed_moves"]
    assert fm["failures"] == fails > 0 and fm["moves"] == moves
    assert all(n == made + stayed + other for *_, n, made, stayed, other in fm["top"])
    assert "## Why go-to fails: where the failed go-tos spent their moves" in text


def test_results_do_not_depend_on_jobs_or_order(tiny_run, tmp_path):
    spec, out2 = tiny_run
    out1 = tmp_path / "jobs1"
    _run(spec, out1, jobs=1)
    assert _numbers(out1) == _numbers(out2)
    # comparing several experiments: every setting of each, named experiment:setting; the same
    # experiment twice on the same seeds is told apart by its place on the command line
    cmp_dir = tmp_path / "cmp"
    assert cli_main(["report", str(out1), str(out2), "--out", str(cmp_dir)]) == 0
    text = (cmp_dir / "report.md").read_text()
    assert "| tiny#1:ref | tiny#1:pt |" in text and "| tiny#1:ref | tiny#2:ref |" in text
    assert "## Comparisons between settings" in text and "no data" not in text
    assert cli_main(["report", str(out1), str(out2), "--summary", str(tmp_path / "results.md")]) == 0
    summary = (tmp_path / "results.md").read_text()
    assert "| ref | 2 |" in summary and "Seeds 0–1." in summary  # each experiment says which seeds


@pytest.mark.slow
def test_ray_backend_on_a_real_local_ray_gives_the_same_numbers(tiny_run, tmp_path):
    pytest.importorskip("ray")
    spec, out2 = tiny_run
    out = tmp_path / "ray"
    res = _run(spec, out, jobs=2, backend="ray")
    assert res["failed"] == []
    assert _numbers(out) == _numbers(out2)
    import ray

    assert not ray.is_initialized()  # the runner shut down the Ray it started


def test_resume_after_a_kill_never_reruns_a_finished_cell(tiny_run, tmp_path):
    spec, out2 = tiny_run
    out = tmp_path / "killed"
    # a SIGKILLed driver cannot clean up its temporary directory: keep it in the test's own
    env = {**os.environ, "PYTHONPATH": str(ROOT), "TMPDIR": str(tmp_path)}
    proc = subprocess.Popen([sys.executable, "-m", "server.cli", "experiment", str(spec), "--out", str(out),
                             "--jobs", "1", "--no-progress"], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    first = out / "cells/ref/seed-0/cell.json"
    deadline = time.monotonic() + 240
    while not first.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert first.exists()
    os.kill(proc.pid, signal.SIGKILL)  # no clean-up at all
    proc.wait(timeout=30)
    stamp = first.stat().st_mtime_ns
    done_before = sorted(str(p.relative_to(out)) for p in out.glob("cells/*/*/cell.json"))
    assert len(done_before) < 4
    res = _run(spec, out, jobs=1, resume=True)
    assert res["cells"] == 4 - len(done_before) and res["failed"] == []
    assert first.stat().st_mtime_ns == stamp
    assert _numbers(out) == _numbers(out2)


def test_a_bad_cell_is_reported_and_the_others_finish(tmp_path, monkeypatch):
    spec = _toml(tmp_path, TINY.replace('seeds = "0-1"', 'seeds = "0-2"'))
    real = ex._train_cell

    def flaky(task, *a, **kw):
        if task["setting"] == "ref" and task["seed"] == 1:
            raise FloatingPointError("diverged on purpose")
        if task["setting"] == "ref" and task["seed"] == 2:
            os._exit(7)  # the process dies without a word
        return real(task, *a, **kw)

    monkeypatch.setattr(ex, "_train_cell", flaky)  # inherited by the forked cells
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(ex.tempfile, "tempdir", str(scratch))  # where the driver and its cells make theirs
    out = tmp_path / "out"
    res = _run(spec, out, jobs=2)
    assert sorted(res["failed"]) == ["pt seed 1", "pt seed 2", "ref seed 1", "ref seed 2"]
    assert list(scratch.iterdir()) == []  # not even the directory of the cell that died without a word
    assert ex.cell_status(out, "ref", 0) == "ok" and ex.cell_status(out, "pt", 0) == "ok"
    bad = json.loads((out / "cells/ref/seed-2/cell.json").read_text())
    assert "exit code 7" in bad["error"]
    from lab.report import write_report

    text = write_report([out])[0].read_text()
    assert "## Cells that failed" in text and "diverged on purpose" in text and "continues ref seed 1" in text


def test_reuse_copies_cells_with_the_same_work_only(tiny_run, tmp_path):
    _, out2 = tiny_run
    spec = _toml(tmp_path, TINY.replace('name = "tiny"', 'name = "again"'), "again.toml")
    out = tmp_path / "reused"
    exp = load_spec(str(spec))
    res = run_experiment(exp, out, progress=False, reuse=[out2])
    assert res["cells"] == 0  # every cell had the same work in out2
    a, b = _numbers(out), _numbers(out2)
    for k in b:
        assert a[k]["files"] == b[k]["files"] and a[k]["arrays"] == b[k]["arrays"]
    changed = _toml(tmp_path, TINY.replace('name = "tiny"', 'name = "x"').replace("iterations = 8", "iterations = 6")
                    .replace("eval_at = [4, 8]", "eval_at = [3, 6]"), "x.toml")
    exp = scaled(load_spec(str(changed)), None, None)
    found = ex.find_reusable([out2])
    assert not any(json.dumps(ex.cell_task(exp, s, 0)["work"], sort_keys=True) in found for s in exp.settings)


def test_a_decision_rule_is_judged_on_the_seeds_it_names_only():
    from lab.report import SettingData, decision_section, judge_decision

    def cell(seed, rate, visited=20):
        return {"seed": seed, "n_states": 25, "evals": {"2000": {"directions": {"back->right": {"rate": rate}}}},
                "curve": {"iteration": [1000], "visited_states": [visited]}, "status": "ok"}

    def setting(name, rates, evaluate=None):
        spec = {"name": name, "eval_at": [2000], **({"evaluate": evaluate} if evaluate else {})}
        return SettingData(name, spec, [cell(i, r, 18 + i % 3) for i, r in enumerate(rates)])

    low, high = setting("b", [0.1, 0.2, 0.1, 0.3, 0.2]), setting("a", [0.8, 0.9, 0.7, 0.9, 1.0])
    rule = {"a": "a", "b": "b", "measure": "goto", "seeds": [0, 1, 2, 3, 4], "p": 0.05, "then": "adopt a"}
    met = judge_decision(rule, [low, high])
    assert met["outcome"] == "met" and met["test"]["p"] < 0.05 and met["test"]["method"] == "exact"
    assert judge_decision({**rule, "a": "b", "b": "a"}, [low, high])["outcome"] == "not met"  # b is not above a
    assert judge_decision({**rule, "p": 0.001}, [low, high])["outcome"] == "not met"  # 5 + 5 seeds cannot reach it
    elsewhere = judge_decision({**rule, "seeds": list(range(100, 105))}, [low, high])
    assert elsewhere["outcome"] == "not judged here" and "100–104" in elsewhere["why"]
    states = judge_decision({**rule, "measure": "states-1000"}, [low, high])
    assert states["outcome"] == "not met" and states["test"]["mean"] == [18.8, 18.8]
    # two evaluations of the same brains are judged paired, seed by seed
    again = setting("a2", [0.9, 1.0, 0.8, 1.0, 1.0], evaluate="a")
    paired = judge_decision({**rule, "a": "a2", "b": "a"}, [high, again])
    assert paired["test"].get("paired") and paired["outcome"] == "not met"  # 5 pairs: p >= 0.0625
    results: dict = {}
    lines = decision_section({"decisions": [rule]}, [low, high], results)
    assert lines[0] == "## Decision rules" and "**met**" in "\n".join(lines) and "adopt a" in "\n".join(lines)
    assert results["decisions"][0]["outcome"] == "met"
    assert decision_section({}, [low, high], {}) == []


def test_decision_rules_are_stored_when_the_run_starts_and_judged_by_its_report(tiny_run, tmp_path, capsys):
    _, whole = tiny_run
    text = TINY.replace("[[setting]]\nname = \"pt\"", "[[setting]]\nname = \"ra\"\ngrid = \"5x5\"\nchooser = \"ra\"\n"
                        "iterations = 8\neval_at = [4, 8]\n\n[[setting]]\nname = \"pt\"")
    text += '\n[[decision]]\na = "ra"\nb = "ref"\nthen = "random actions win"\n'
    spec = _toml(tmp_path, text, "dec.toml")
    out = tmp_path / "dec"
    assert run_experiment(load_spec(str(spec)), out, progress=False, reuse=[whole])["failed"] == []
    stored = json.loads((out / "experiment.json").read_text())
    assert stored["decisions"] == [{"a": "ra", "b": "ref", "measure": "goto", "seeds": [0, 1], "p": 0.05,
                                    "then": "random actions win"}]
    assert cli_main(["report", str(out)]) == 0
    report = (out / "report.md").read_text()
    assert "## Decision rules" in report and "ra above ref on mean go-to success" in report
    data = json.loads((out / "results.json").read_text())
    assert data["decisions"][0]["outcome"] == "not met"  # two seeds cannot reach p < 0.05
    # a rule changed after the first cell ran is refused on --resume, and nothing is touched
    before = (out / "experiment.json").read_text()
    changed = _toml(tmp_path, text.replace("p = 0.05", "").replace('then = "random', 'p = 0.5\nthen = "random'), "dec2.toml")
    capsys.readouterr()
    assert cli_main(["experiment", str(changed), "--out", str(out), "--resume"]) == 2
    assert "[[decision]] rules differ" in capsys.readouterr().err
    assert (out / "experiment.json").read_text() == before


def test_pooled_seed_sets_give_the_report_of_one_run_over_all_their_seeds(tiny_run, tmp_path, capsys):
    spec, whole = tiny_run
    parts = []
    for seed in (1, 0):  # runs of the same experiment on disjoint seed sets, in any order
        exp = load_spec(str(spec))
        exp.seeds = [seed]
        parts.append(tmp_path / f"seed{seed}")
        assert run_experiment(exp, parts[-1], progress=False, reuse=[whole])["cells"] == 0
    assert cli_main(["report", str(whole), "--out", str(tmp_path / "whole")]) == 0
    assert cli_main(["report", *map(str, parts), "--pool", "--out", str(tmp_path / "pooled")]) == 0
    a = json.loads((tmp_path / "whole/results.json").read_text())
    b = json.loads((tmp_path / "pooled/results.json").read_text())
    assert b["settings"] == a["settings"] and b["comparisons"] == a["comparisons"] and b["cells"] == a["cells"]
    assert b["pooled"] == [str(p) for p in parts] and b["specs"][0]["seeds"] == [0, 1]
    text = (tmp_path / "pooled/report.md").read_text()
    assert "Pooled over 2 runs" in text and text.count("(called from Python)") == 2  # both runs' provenance
    # and a split seen twice was one run: the same seed in two DIRs, or two experiments, are refused
    capsys.readouterr()
    assert cli_main(["report", str(whole), str(parts[0]), "--pool", "--out", str(tmp_path / "bad")]) == 2
    assert "seed 1 is in both" in capsys.readouterr().err
    other = tmp_path / "other"
    exp = load_spec(str(_toml(tmp_path, TINY.replace('name = "tiny"', 'name = "other"'), "other.toml")))
    exp.seeds = [5]
    run_experiment(exp, other, progress=False)
    assert cli_main(["report", str(parts[0]), str(other), "--pool", "--out", str(tmp_path / "bad")]) == 2
    assert "holds experiment 'other'" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


@pytest.mark.slow
def test_every_builtin_runs_at_a_tiny_size(tmp_path):
    for name in builtin_names():
        exp = scaled(load_spec(name), 3 if name != "unit" else 50, 1)
        exp.seeds = [0]
        for s in exp.settings:
            s.eval_max_steps = 1
            s.eval_at = s.eval_at[-1:] if not s.regain else s.eval_at
        out = tmp_path / name
        res = run_experiment(exp, out, jobs=2, progress=False)
        assert res["failed"] == [], (name, res)
        from lab.report import write_report

        text = write_report([out])[0].read_text()
        assert ("## Go-to tests" in text) == (name != "unit")
        assert ("## Results" in text) == (name == "unit")


def test_a_setting_without_learner_is_the_thesis_learner_whatever_train_defaults_to(tmp_path, monkeypatch):
    import server.learner_flags as flags

    monkeypatch.setattr(flags, "DEFAULT_LEARNER", "extended")
    spec = _toml(tmp_path, """
name = "pinned"
seeds = "0"
trials = 1
eval_max_steps = 1

[[setting]]
name = "plain"
grid = "5x5"
iterations = 4

[[setting]]
name = "ext"
grid = "5x5"
learner = "extended"
iterations = 4

[[setting]]
name = "l5"
grid = "5x5"
chooser = "mass"
iterations = 4
""", "pinned.toml")
    assert _run(spec, tmp_path / "out", jobs=1)["failed"] == []

    def agent(name):
        return json.loads((tmp_path / f"out/cells/{name}/seed-0/config.json").read_text())["agent"]

    assert agent("plain")["learner"] == "thesis" and agent("plain")["chooser"] == "ac"
    assert agent("ext")["learner"] == "extended"
    # options without a learner are the thesis learner with them (here: L5 is also extended)
    assert agent("l5")["chooser"] == "mass" and agent("l5")["fail_value"] == "none"
    # while curiosom train itself now follows the (patched) default
    assert cli_main(["train", "--fast", "--no-progress", "--no-plots", "--iterations", "2",
                     "--out", str(tmp_path / "t")]) == 0
    assert json.loads((tmp_path / "t/config.json").read_text())["agent"]["learner"] == "extended"


EVAL_ONLY = TINY + """
[[setting]]
name = "again"
evaluate = "ref"

[[setting]]
name = "exact"
evaluate = "ref"
eval_goto = ["exact"]
eval_at = [8]
trials = 2

[[setting]]
name = "pt-widen"
evaluate = "pt"
eval_goto = ["widen"]
"""


def test_an_evaluate_only_setting_re_evaluates_the_same_brains_and_is_paired(tmp_path):
    from lab.evaluate import evaluate_run
    from lab.report import write_report

    spec = _toml(tmp_path, EVAL_ONLY, "ev.toml")
    out = tmp_path / "out"
    assert _run(spec, out, jobs=2)["failed"] == []
    differs = []
    for seed in (0, 1):
        ref, again, exact = (out / f"cells/{n}/seed-{seed}" for n in ("ref", "again", "exact"))
        # no training, no copies of the brains: only the evaluations are the cell's own files
        assert sorted(p.name for p in exact.iterdir()) == ["cell.json", "eval-8.json"]
        # the brain's own go-to on the same checkpoints and trial seeds: the very same records
        for p in (4, 8):
            assert (again / f"eval-{p}.json").read_bytes() == (ref / f"eval-{p}.json").read_bytes()
        direct = evaluate_run(ref / "checkpoints/8.npz", trials=2, seed=seed, max_steps=1,
                              goto={"goto_explore": False})["records"]
        got = json.loads((exact / "eval-8.json").read_text())
        assert got == json.loads(json.dumps(direct))
        own = [r for r in json.loads((ref / "eval-8.json").read_text()) if r["trial"] == 0]
        differs.append([r for r in got if r["trial"] == 0] != own)
        res = json.loads((exact / "cell.json").read_text())
        assert res["evaluated"] == {"setting": "ref", "seed": seed} and res["evals"]["8"]["goto_explore"] is False
        assert res["curve"] == json.loads((ref / "cell.json").read_text())["curve"]
        ptw = json.loads((out / f"cells/pt-widen/seed-{seed}/cell.json").read_text())
        assert ptw["evals"]["4"]["goto_widen"] is True and ptw["start_iteration"] == 8
    assert any(differs)  # exact postures are another go-to: the same trials end elsewhere
    text = write_report([out])[0].read_text()
    results = json.loads((out / "results.json").read_text())
    paired = {(c["a"], c["b"]) for c in results["comparisons"] if c.get("paired")}
    assert paired == {("ref", "again"), ("ref", "exact"), ("again", "exact"), ("pt", "pt-widen")}
    assert "Wilcoxon signed-rank" in text and "none: ref's brains" in text
    # failures split by the brain's belief: every trial of the last point counted once
    for name, trials in (("ref", 1), ("exact", 2)):
        tot = results["settings"][name]["belief"]["total"]
        assert tot["trials"] == 2 * 9 * trials and tot["failed_believed"] <= tot["believed"] <= tot["trials"]
        per_cell = [json.loads((out / f"cells/{name}/seed-{s}/cell.json").read_text())["evals"]["8"]["directions"]
                    for s in (0, 1)]
        assert tot["successes"] == sum(d["successes"] for dirs in per_cell for d in dirs.values())
    assert "## Why go-to fails" in text and "success when believed" in text
    # failures split by whether the body got to the goal posture: the one-way tests (7 of the 9
    # directions; the rolls make no claim), counted from each cell's own records
    for name, trials in (("ref", 1), ("exact", 2)):
        lg = results["settings"][name]["left_goal"]["total"]
        assert lg["trials"] == 2 * 7 * trials
        recs = [r for s in (0, 1) for r in json.loads((out / f"cells/{name}/seed-{s}/eval-8.json").read_text())
                if "legs" not in r]
        assert lg["successes"] == sum(r["success"] for r in recs)
        assert lg["failed_left_goal"] == sum(not r["success"] and r["to"] in r["postures"][1:] for r in recs)
    assert "## Why go-to fails: did the body get there and leave" in text
    # a cell summarised before the count existed gets it from its eval-P.json records
    cell = out / "cells/ref/seed-0/cell.json"
    res0 = json.loads(cell.read_text())
    for d in res0["evals"]["8"]["directions"].values():
        d.pop("failed_left_goal", None)
    cell.write_text(json.dumps(res0))
    again_results = json.loads((write_report([out])[0].parent / "results.json").read_text())
    assert again_results["settings"]["ref"]["left_goal"] == results["settings"]["ref"]["left_goal"]
    # two experiments compared together: the same setting name is not the same brains
    import shutil

    other = tmp_path / "other"
    shutil.copytree(out, other)
    spec_b = json.loads((other / "experiment.json").read_text())
    (other / "experiment.json").write_text(json.dumps({**spec_b, "name": "tiny-b"}))
    write_report([out, other], out=tmp_path / "both")
    comps = json.loads((tmp_path / "both/results.json").read_text())["comparisons"]
    kinds = {(c["a"], c["b"]): bool(c.get("paired")) for c in comps}
    assert kinds[("tiny:ref", "tiny:again")] and kinds[("tiny-b:ref", "tiny-b:exact")]
    assert not kinds[("tiny:ref", "tiny-b:ref")] and not kinds[("tiny:again", "tiny-b:again")]
    states = text.split("## States visited", 1)[1].split("\n## ", 1)[0]
    assert "| ref |" in states and "| exact |" not in states  # the same learning is not listed twice


def test_evaluate_only_cells_are_reused_by_their_work_and_skipped_when_their_brains_failed(tmp_path, monkeypatch):
    spec = _toml(tmp_path, EVAL_ONLY, "ev.toml")
    first = tmp_path / "first"
    real = ex._train_cell

    def flaky(task, *a, **kw):
        if task["setting"] == "ref" and task["seed"] == 1:
            raise FloatingPointError("diverged on purpose")
        return real(task, *a, **kw)

    monkeypatch.setattr(ex, "_train_cell", flaky)
    res = _run(spec, first, jobs=2)
    assert sorted(res["failed"]) == ["again seed 1", "exact seed 1", "pt seed 1", "pt-widen seed 1", "ref seed 1"]
    assert "evaluates ref seed 1, which failed" in json.loads((first / "cells/exact/seed-1/cell.json").read_text())["error"]
    monkeypatch.setattr(ex, "_train_cell", real)
    # a brain the driver cannot read fails that cell only, with the reason on one line
    lost = tmp_path / "lost"
    exp = load_spec(str(spec))
    exp.seeds = [0]
    real_inputs = ex.evaluate_inputs

    def missing(src, eval_at):
        if eval_at == [8]:  # exact's
            raise FileNotFoundError(f"{src}/checkpoints/8.npz")
        return real_inputs(src, eval_at)

    monkeypatch.setattr(ex, "evaluate_inputs", missing)
    res = run_experiment(exp, lost, progress=False)
    assert res["failed"] == ["exact seed 0"] and ex.cell_status(lost, "again", 0) == "ok"
    assert "its input is missing: FileNotFoundError" in json.loads((lost / "cells/exact/seed-0/cell.json").read_text())["error"]
    monkeypatch.setattr(ex, "evaluate_inputs", real_inputs)
    other = _toml(tmp_path, EVAL_ONLY.replace('eval_goto = ["widen"]', 'eval_goto = ["exact", "widen"]'), "ev2.toml")
    second = tmp_path / "second"
    exp = load_spec(str(other))
    exp.seeds = [0]
    res = run_experiment(exp, second, progress=False, reuse=[first])
    assert res["cells"] == 1  # only pt-widen's go-to changed; every other cell's work is in `first`
    assert json.loads((second / "cells/pt-widen/seed-0/cell.json").read_text())["evals"]["4"]["goto_explore"] is False


def test_states_are_compared_between_trained_settings_only():
    """An evaluate-only setting's states are its source's: comparing them again would repeat rows."""
    from lab.report import SettingData, comparisons

    def cell(seed, shift):
        its = list(range(0, 1001))
        return {"seed": seed, "curve": {"iteration": its, "visited_states": [min(25, i // 40 + shift) for i in its]},
                "evals": {"1000": {"directions": {"back->right": {"rate": 0.1 * shift}}}}}

    def setting(name, shift, evaluate=None):
        spec = {"name": name, "eval_at": [1000], **({"evaluate": evaluate} if evaluate else {})}
        return SettingData(name, spec, cells=[cell(s, shift + s % 2) for s in range(4)])

    comps = comparisons([setting("a", 1), setting("b", 3), setting("b-10", 3, evaluate="b")])
    rows = {(c["a"], c["b"], c["metric"].split(" by ")[0].split(" at ")[0]) for c in comps}
    assert ("a", "b", "states visited") in rows and ("a", "b", "mean go-to success") in rows
    assert ("a", "b-10", "mean go-to success") in rows and ("b", "b-10", "mean go-to success") in rows
    assert not any(m == "states visited" and "b-10" in (x, y) for x, y, m in rows)


def test_drift_counts_high_pairs_that_fall_in_the_continuation_only_on_the_same_body():
    _drift_settings()


def _drift_settings():
    """Issue 12's drift target: a (seed, direction) at >= 0.8 at the source's last point that is
    below 0.5 at any point of the continuation falls; a continuation without an arm is not drift."""
    from lab.report import SettingData, drift_section

    def cell(seed, evals):
        return {"seed": seed, "evals": {str(p): {"trials": 3, "directions": {d: {"rate": r} for d, r in rates.items()}}
                                        for p, rates in evals.items()}}

    src = SettingData("ref", {"name": "ref", "eval_at": [1000, 2000]}, cells=[
        cell(0, {1000: {"a": 0.0, "b": 0.0}, 2000: {"a": 1.0, "b": 0.8, "c": 0.7}}),
        cell(1, {1000: {"a": 1.0}, 2000: {"a": 0.5, "b": 1.0, "c": None}})])
    long = SettingData("long", {"name": "long", "continue": "ref", "options": {}, "eval_at": [1500, 3500]}, cells=[
        cell(0, {1500: {"a": 0.4, "b": 1.0, "c": 0.0}, 3500: {"a": 1.0, "b": 0.5}}),
        cell(1, {1500: {"a": 0.0, "b": 0.6}, 3500: {"b": 0.49}})])
    pt = SettingData("PT", {"name": "PT", "continue": "ref", "options": {"remove-arm": "left"}, "eval_at": [1500, 3500]}, cells=long.cells)
    same = SettingData("same", {"name": "same", "continue": "ref", "options": {}, "eval_at": [3500]}, cells=[
        cell(0, {3500: {"a": 1.0, "b": 1.0}}), cell(1, {3500: {"b": 0.9}})])
    results: dict = {}
    lines = drift_section([src, long, pt, same], results)
    _check_drift(results, lines)
    return src, long, pt, same


def _check_drift(results, lines):
    d = results["long"]["drift"]
    # high at 2,000: (0, a), (0, b), (1, b); c at 0.7 is not high, and seed 1's a at 0.5 is not either
    assert d["point"] == 2000 and d["high"] == 3 and d["fell"] == 2
    assert d["pairs_fell"] == [{"seed": 0, "direction": "a", "first_below_at": 1500},
                               {"seed": 1, "direction": "b", "first_below_at": 3500}]
    assert d["per_seed"] == {"0": {"high": 2, "fell": 1}, "1": {"high": 1, "fell": 1}}
    assert results["same"]["drift"]["fell"] == 0
    assert "PT" not in results  # the arm's loss is read by the regain table, not as drift
    text = "\n".join(lines)
    assert "| long | ref | 2000 | 3 | 2 | 0.67 | missed |" in text and "| same | ref | 2000 | 3 | 0 | 0.00 | met |" in text
    assert "long vs same: 2 of 3 against 0 of 3 fell, p = 0.400." in text


def test_roll_failures_count_sitting_up_and_the_first_failed_leg(tmp_path):
    from lab.report import SettingData, last_records, roll_failures, roll_section

    def leg(a, b, ok, end):
        return {"from": a, "to": b, "success": ok, "final_posture": end}

    full = [leg("back", "right", True, "right"), leg("right", "belly", True, "belly"),
            leg("belly", "left", True, "left"), leg("left", "back", True, "back")]
    records = [
        {"direction": "roll cw", "success": True, "sat_up": False, "legs": full},
        {"direction": "roll cw", "success": False, "sat_up": True, "legs": full},  # every leg, but sat up
        {"direction": "roll ccw", "success": False, "sat_up": True,
         "legs": [leg("back", "left", False, "sitting")]},
        {"direction": "roll ccw", "success": False, "sat_up": False,
         "legs": [leg("back", "left", True, "left"), leg("left", "belly", False, "back")]},
        {"direction": "back->belly", "success": False, "steps": []},  # not a roll
    ]
    (tmp_path / "eval-2000.json").write_text(json.dumps(records))
    cell = {"seed": 0, "evals": {"2000": {"directions": {}}}}
    got = roll_failures(last_records(cell, tmp_path))
    assert got == {"trials": 4, "successes": 1, "sat_up": 2, "legs_done_sat_up": 1,
                   "first_failed_leg": {"back->left ended sitting": 1, "left->belly ended back": 1}}
    assert roll_failures(last_records({"seed": 0, "evals": {}}, tmp_path)) is None
    results: dict = {}
    lines = roll_section([SettingData("a", {"name": "a"}, cells=[{**cell, "roll_failures": got}] * 2)], results)
    assert results["a"]["roll_failures"]["trials"] == 8 and results["a"]["roll_failures"]["legs_done_sat_up"] == 2
    assert "| a | 8 | 2 | 4 (50 %) | 2 | back->left ended sitting 2, left->belly ended back 2 |" in lines


def test_skill_turnover_counts_pairs_gained_and_lost_between_the_last_points():
    from lab.report import drift_section

    src, long, pt, same = _drift_settings()
    results: dict = {}
    lines = drift_section([src, long, pt, same], results)
    t = results["long"]["turnover"]
    # 2,000 -> 3,500: seed 0 keeps a and b (c has no rate at 3,500); seed 1 loses b (1.0 -> 0.49),
    # and its a (0.5 works) has no rate at 3,500
    assert (t["from"], t["to"], t["seeds"]) == (2000, 3500, 2)
    assert (t["from_iteration"], t["to_iteration"]) == (2000, 3500)  # no start_iteration in these cells
    assert t["total"] == {"before": 3, "after": 2, "gained": 0, "lost": 1}
    assert t["directions"]["b"] == {"before": 2, "after": 1, "gained": 0, "lost": 1}
    assert results["same"]["turnover"]["total"] == {"before": 3, "after": 3, "gained": 0, "lost": 0}
    text = "\n".join(lines)
    assert "| long | ref | 2,000 → 3,500 | 2 | 3 | 2 | 0 | 1 | b +0/−1 |" in text
    assert "| same | ref | 2,000 → 3,500 | 2 | 3 | 3 | 0 | 0 | none |" in text


def test_the_drift_section_draws_go_to_over_the_whole_run(tmp_path):
    from lab.report import drift_section

    src, long, pt, same = _drift_settings()
    lines = drift_section([src, long, pt, same], {}, tmp_path)
    png = tmp_path / "goto-run.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    assert "![go-to over the run](goto-run.png)" in lines
    assert not any("goto-run" in line for line in drift_section([src, long, pt, same], {}))  # no out, no plot


def test_the_summary_gives_each_continuation_its_drift(monkeypatch, tmp_path):
    import lab.report as report

    settings = _drift_settings()
    spec = {"name": "d", "title": "drift", "seeds": [0, 1], "runs": []}
    monkeypatch.setattr(report, "load_experiment", lambda d, prefix="": (spec, list(settings)))
    monkeypatch.setattr(report, "timing", lambda s: [""] * 4)
    text = report.summary_markdown([tmp_path])
    assert "- long: 2 of 3 fell. Pairs working (≥ 0.5) from iteration 2,000 to 3,500: 3 → 2, 0 gained and 1 lost." in text
    assert "- same: 0 of 3 fell." in text and "- PT:" not in text


def test_posture_time_counts_shares_the_two_most_visited_and_the_commonest_pair(tmp_path):
    from lab.report import posture_time

    seq = ["back"] * 4 + ["belly", "left", "belly", "left", "belly", "right", "back", "sitting"]
    m = tmp_path / "metrics.jsonl"
    m.write_text("".join(json.dumps({"iteration": i + 1, "posture": p}) + "\n" for i, p in enumerate(seq)))
    got = posture_time(m)
    assert got["iterations"] == 12 and got["share"]["back"] == 5 / 12 and got["share"]["belly"] == 3 / 12
    assert got["top2"] == 8 / 12  # back 5 + belly 3
    # 8 changes: back-belly, belly-left x4, belly-right, right-back, back-sitting; belly<->left is 4 of 8
    assert got["top_pair"] == ["belly", "left"] and got["top_pair_share"] == 4 / 8
    assert got["states"] == {}  # no brain state in these rows
    m.write_text("".join(json.dumps({"iteration": i + 1, "posture": p, "state": st}) + "\n"
                         for i, (p, st) in enumerate([("right", 14), ("right", 9), ("right", 9), ("back", 2)])))
    assert posture_time(m)["states"] == {"right": {"14": 1, "9": 2}, "back": {"2": 1}}
    m.write_text(json.dumps({"iteration": 1, "state": 3}) + "\n")  # a real robot's log: no ground truth
    assert posture_time(m) is None


def test_settings_runs_only_those_and_what_they_need_then_resume_adds_the_rest(tmp_path):
    """--settings pt runs pt and ref (pt continues ref's brains); a later --resume without it
    runs nothing twice and adds the rest, and the cells are those of a whole run."""
    spec = _toml(tmp_path, TINY + '\n[[setting]]\nname = "ra"\ngrid = "5x5"\nchooser = "ra"\niterations = 8\neval_at = [8]\n')
    exp = load_spec(str(spec))
    assert ex.settings_needed(exp, "pt") == {"pt", "ref"} and ex.settings_needed(exp, "ra") == {"ra"}
    out = tmp_path / "out"
    res = run_experiment(exp, out, progress=False, only={"pt", "ref"})
    assert res["failed"] == [] and res["cells"] == 4
    assert sorted(p.parent.parent.name for p in out.glob("cells/*/seed-*/cell.json")) == ["pt", "pt", "ref", "ref"]
    assert cli_main(["report", str(out)]) == 0  # a report with a setting that has no cells yet
    assert "ra" in (out / "report.md").read_text()
    # the summary says which settings --settings left out, instead of a row of blanks for them
    assert cli_main(["report", str(out), "--summary", str(tmp_path / "partial.md")]) == 0
    partial = (tmp_path / "partial.md").read_text()
    assert "| ref | 2 |" in partial and "| ra |" not in partial
    assert "Not run here (every run's `--settings` left them out): ra." in partial
    assert json.loads((out / "experiment.json").read_text())["runs"][0]["settings"] == ["pt", "ref"]
    res = run_experiment(load_spec(str(spec)), out, progress=False, resume=True)
    assert res["cells"] == 2  # only ra's two seeds
    assert cli_main(["report", str(out), "--summary", str(tmp_path / "whole.md")]) == 0
    assert "| ra | 2 |" in (tmp_path / "whole.md").read_text()  # a later run without --settings ran it
    assert "Not run here" not in (tmp_path / "whole.md").read_text()
    whole = tmp_path / "whole"
    run_experiment(load_spec(str(spec)), whole, progress=False)
    assert _numbers(out) == _numbers(whole)
