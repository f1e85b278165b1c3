"""Evaluation bookkeeping: online summary by hand, torn-log recovery."""

import json

import pytest

from rerank.evaluate import ResultLog, summarise_online


def _rows(key, outcomes):
    return [{"key": key, "episode": i, "success": bool(s), "return": float(s)} for i, s in enumerate(outcomes)]


def test_online_summary_by_hand():
    base = [1, 0, 0, 0]
    rep1 = [0, 1, 0, 0]
    rer = [1, 1, 1, 0]
    rows = _rows("base#0", base) + _rows("base#1", rep1) + _rows("reranked@2", rer) + _rows("random@2", [0, 0, 1, 0])
    out = summarise_online(rows, episodes=4, ns=[2], m=2)
    arms = {(a["arm"], a["n"]): a for a in out["arms"]}
    assert arms[("base", 1)]["success_rate"] == 0.25
    # pass@2 from 2 samples = any success: starts 0 and 1 -> 0.5
    assert arms[("oracle", 2)]["success_rate"] == 0.5
    assert arms[("reranked", 2)]["success_rate"] == 0.75
    # headroom (0.75 - 0.25) / (0.5 - 0.25) = 2.0: reranking beat the oracle estimate
    assert out["headroom_captured"]["2"] == pytest.approx(2.0)
    # McNemar: base fails & reranked succeeds on starts 1, 2; no reverse pairs -> exact p = 2 * 0.5^2
    assert out["mcnemar_p"]["2"] == pytest.approx(0.5)
    assert arms[("base", 1)]["ci_low"] < 0.25 < arms[("base", 1)]["ci_high"]


def test_result_log_survives_a_torn_last_line(tmp_path):
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps({"key": "base#0", "episode": 0, "success": True, "return": 1.0}) + "\n" + '{"key": "base#0", "epi')
    log = ResultLog(path)
    assert log.done("base#0") == {0}
    log.append({"key": "base#0", "episode": 1, "success": False, "return": 0.0})
    log.close()
    again = ResultLog(path)
    assert again.done("base#0") == {0, 1}
    again.close()
