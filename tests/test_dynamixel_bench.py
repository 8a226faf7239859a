"""``curiosom bench hardware`` runs end to end and reports its three bus conditions (not timed)."""
from __future__ import annotations

import json

import pytest

from server.cli import main


def test_bench_hardware_reports_three_bus_conditions(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["bench", "hardware", "--iterations", "2", "--t-move", "0.15", "--t-rest", "0.3", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    rows = {r["condition"]: r for r in out["conditions"]}
    assert list(rows) == ["clean", "5% dropped", "3 ms delay"]
    assert out["target_ratio"] == 1.03
    for r in rows.values():
        assert r["iterations"] == 2 and r["median_s"] > 0.45 and r["p95_s"] >= r["median_s"]
        assert r["target_s"] == pytest.approx(1.03 * 0.45)
        assert r["reconnects"] == 0
    # The conditions really are different buses.
    assert rows["clean"]["replies_dropped"] == 0 and rows["3 ms delay"]["replies_dropped"] == 0
    assert rows["5% dropped"]["replies_dropped"] > 0
    assert rows["5% dropped"]["comm_errors"].get("timeout", 0) >= rows["5% dropped"]["replies_dropped"]
    assert rows["3 ms delay"]["delay_ms"] == 3.0
    # Three bad replies in a row from one servo cost one observation a little time, no fault.
    rec = out["recovery"]
    assert rec["read_recoveries"] == 2 * rec["repeats"] and rec["faults"] == 0
    assert rec["corrupt_x3_ms"] > rec["clean_ms"] and rec["drop_x3_ms"] > rec["corrupt_x3_ms"]


def test_bench_hardware_refuses_bad_numbers(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["bench", "hardware", "--iterations", "0"])
    assert e.value.code == 2
    assert "must be a positive integer" in capsys.readouterr().err
