"""rerank.headline: the verdict computed from a report's numbers (gain, no difference, loss, a gated
critic, return-only tasks), and report.html / report.md opening with the headline whose figures are
report.json's (the online section built by the evaluator's own summarise_online)."""

from __future__ import annotations

import json
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from rl.outputs import json_safe
from rerank.eval_online import summarise_online
from rerank.headline import ALPHA, GATE_MARK, headline, verdict
from rerank.report import write_report
from rerank.report_tables import fmt, fmt_p, pct


# --------------------------------------------------------------------------------------------
# report dicts from episode rows, through the evaluator's summary
# --------------------------------------------------------------------------------------------


def _rows(key: str, outcomes: np.ndarray, returns: np.ndarray | None = None, chose_base: int | None = None) -> list[dict]:
    rets = outcomes.astype(float) if returns is None else returns
    rows = []
    for e, (ok, ret) in enumerate(zip(outcomes, rets)):
        row = {
            "key": key,
            "episode": e,
            "success": bool(ok),
            "return": float(ret),
            "discounted_return": 0.9 * float(ret),
            "start_digest": f"{e:016x}",
            "steps": 40 if ok else 120,
        }
        if chose_base is not None:  # a reranked arm: 5 decisions, that many of them executed the base's own draw
            row.update(n_decisions=5, chose_base=chose_base)
        rows.append(row)
    return rows


def _success_report(
    base_k: int,
    reranked_k: int,
    episodes: int = 100,
    oracle_k: int | None = None,
    chose_base: int = 1,
    warnings: list[str] | None = None,
) -> dict:
    """base succeeds on the first ``base_k`` starts, reranked-of-4 on the first ``reranked_k`` (so
    every discordant start goes one way), random-of-4 like the base; 4 oracle replicates."""
    first = lambda k: np.arange(episodes) < k  # noqa: E731
    rows = _rows("base#0", first(base_k)) + _rows("random@4", first(base_k))
    rows += _rows("reranked@4", first(reranked_k), chose_base=chose_base)
    oracle_k = max(base_k, reranked_k) if oracle_k is None else oracle_k
    for j in range(1, 4):
        rows += _rows(f"base#{j}", first(oracle_k))
    online = summarise_online(rows, episodes, [4], 4, has_success=True)
    online["variants"] = "unseen"
    return json.loads(json.dumps(json_safe({"online": online, "warnings": warnings or []})))  # as report.json holds it


def _return_report(base: np.ndarray, reranked: np.ndarray) -> dict:
    """A task without a success signal (a gymnasium task): arms compared by paired returns."""
    zeros = np.zeros(base.size, bool)
    rows = _rows("base#0", zeros, base) + _rows("reranked@8", zeros, reranked, chose_base=2)
    online = summarise_online(rows, base.size, [8], 1, has_success=False)
    online["variants"] = "unseen"
    return json.loads(json.dumps(json_safe({"online": online, "config": {"task": {"name": "Hopper-v5"}}, "warnings": []})))


# --------------------------------------------------------------------------------------------
# the verdict
# --------------------------------------------------------------------------------------------


def test_a_significant_gain_is_said_with_its_numbers_and_the_headroom():
    report = _success_report(base_k=40, reranked_k=85, oracle_k=95)
    v = verdict(report)
    vs = next(c for c in report["online"]["vs_base"] if c["arm"] == "reranked")
    assert vs["mcnemar_p"] < ALPHA
    head = report["online"]["headroom_captured"]["4"]
    assert v.level == "gain"
    assert v.text == (
        f"Reranking of 4 raised success from 40.0% to 85.0% (paired McNemar p = {fmt_p(vs['mcnemar_p'])}), "
        f"capturing {100 * head:.0f}% of the oracle's headroom."
    )
    assert f"{100 * head:.0f}%" == "82%"  # (85 - 40) / (95 - 40) of the pass@4 oracle's headroom


def test_no_difference_is_said_with_the_best_arm_and_its_p_value():
    report = _success_report(base_k=40, reranked_k=43)
    vs = next(c for c in report["online"]["vs_base"] if c["arm"] == "reranked")
    assert vs["mcnemar_p"] > ALPHA
    v = verdict(report)
    assert v.level == "none"
    assert v.text.startswith(
        "No arm differs significantly from the base (best: reranked-of-4 at 43.0% against 40.0%, "
        f"paired McNemar p = {fmt_p(vs['mcnemar_p'])})"
    )


def test_a_significantly_worse_arm_is_a_warning():
    report = _success_report(base_k=60, reranked_k=30)
    v = verdict(report)
    assert v.level == "loss"
    assert "No arm differs" not in v.text
    assert v.text.startswith("Warning: reranking of 4 lowered success from 60.0% to 30.0% (paired McNemar p = ")
    assert v.text.endswith("significantly worse than the base.")


@pytest.mark.parametrize("how", ["warning line", "numbers"])
def test_a_critic_gated_off_as_untrusted_is_a_warning(how):
    gate = (
        f"WARNING: critic mc was not better than random at ranking candidates at one state when trained (regret ratio "
        f"1.02 [0.80, 1.30] on 40 held-out states): the safe selector {GATE_MARK} with it"
    )
    # gated: the reranked arm executed the base's draw at every decision, so it equals the base
    report = _success_report(
        base_k=40, reranked_k=40, chose_base=5 if how == "numbers" else 4, warnings=[gate] if how == "warning line" else []
    )
    v = verdict(report)
    assert v.level == "warning"
    assert "No arm differs significantly from the base" in v.text
    if how == "numbers":  # no gate line: what the numbers show, without claiming why
        assert v.text.startswith("Warning: every reranked arm executed the base's own draw at every decision")
    else:
        assert v.text.startswith("Warning: the critic was gated off as untrusted")
        assert "below the headline" not in v.text, "the gate line is said once, not also as 'read the warnings'"


def test_gated_extra_critics_are_named_and_the_main_critics_gain_is_not_called_gated():
    gate = (
        f"WARNING: critic mc:small was not better than random at ranking candidates at one state when trained "
        f"(regret ratio 1.05 [0.73, 1.33] on 20 held-out states): the safe selector {GATE_MARK} with it"
    )
    report = _success_report(base_k=40, reranked_k=85, warnings=[gate])
    report.update(gated_critics=["mc:small"], main_critic="mc")
    v = verdict(report)
    assert v.text.startswith("Warning: critic mc:small was gated off as untrusted")
    assert "the critic was gated off" not in v.text and "Reranking of 4 raised success from 40.0% to 85.0%" in v.text
    # the main critic gated: said of the critic, as before
    report.update(gated_critics=["mc"])
    assert verdict(report).text.startswith("Warning: the critic was gated off as untrusted")
    # no critic gated, though a warning line is there (a field, not the wording, decides)
    report.update(gated_critics=[])
    assert "gated off" not in verdict(report).text


def test_other_warnings_and_unpaired_starts_are_said():
    report = _success_report(base_k=40, reranked_k=85, warnings=["WARNING: critic mc does not rank candidates ..."])
    report["online"]["pairing"] = {"paired": False, "mismatched_episodes": [3]}
    v = verdict(report)
    assert v.level == "warning" and v.text.startswith("Reranking of 4 raised success")
    assert "the comparison is not paired" in v.text and "read the warning below the headline" in v.text


def test_a_return_only_task_is_judged_on_paired_returns():
    rng = np.random.default_rng(0)
    base = rng.normal(100.0, 10.0, 30)
    v = verdict(_return_report(base, base + 25.0 + rng.normal(0, 2.0, 30)))
    assert v.level == "gain" and v.text.startswith(f"Reranking of 8 raised the mean return from {fmt(base.mean(), 2)} to ")
    assert "paired t-test p = " in v.text and "oracle" not in v.text
    same = verdict(_return_report(base, base + rng.normal(0, 2.0, 30)))
    assert same.level == "none" and same.text.startswith("No arm differs significantly from the base (best: reranked-of-8 at ")
    worse = verdict(_return_report(base, base - 25.0 + rng.normal(0, 2.0, 30)))
    assert worse.level == "loss" and "lowered the mean return" in worse.text


def test_without_a_base_arm_there_is_no_headline():
    assert headline({}) is None and headline({"warnings": ["x"]}) is None
    assert verdict({}).level == "none"


# --------------------------------------------------------------------------------------------
# the pages
# --------------------------------------------------------------------------------------------


class _Headline(HTMLParser):
    """The headline section of report.html: its verdict and every figure (key, raw value, shown text)."""

    _VOID = {"img", "br", "meta", "link", "source", "hr", "input"}  # no end tag

    def __init__(self):
        super().__init__()
        self.figs: dict[str, dict] = {}
        self.verdict = ""
        self.level: str | None = None
        self.order: list[str] = []  # ids in page order
        self._open: list[str | None] = []  # per open element: which text it holds (verdict, k, v, d) or None
        self._fig: str | None = None
        self._fig_depth = 0

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        cls = (a.get("class") or "").split()
        if a.get("id"):
            self.order.append(a["id"])
        what = None
        if "fig" in cls:
            self._fig, self._fig_depth = a["data-key"], len(self._open)
            self.figs[self._fig] = {"raw": a.get("data-value"), "k": "", "v": "", "d": ""}
        elif self._fig and cls and cls[0] in ("k", "v", "d"):
            what = cls[0]
        elif tag == "p" and "verdict" in cls:
            what, self.level = "verdict", a.get("data-level")
        if tag not in self._VOID:
            self._open.append(what)

    def handle_endtag(self, tag):
        if tag in self._VOID:
            return
        self._open.pop()
        if self._fig and len(self._open) == self._fig_depth:  # the figure's own div closed
            self._fig = None

    def handle_data(self, data):
        what = next((w for w in reversed(self._open) if w), None)
        if what == "verdict":
            self.verdict += data
        elif what and self._fig:
            self.figs[self._fig][what] += data


def _page(out: Path) -> _Headline:
    parser = _Headline()
    parser.feed((out / "report.html").read_text(encoding="utf-8"))
    return parser


def _arm(report: dict, arm: str, n: int) -> dict:
    return next(a for a in report["online"]["arms"] if a["arm"] == arm and a["n"] == n)


def test_report_html_opens_with_the_headline_of_report_json_for_a_success_task(tmp_path):
    (tmp_path / "report.json").write_text(json.dumps(_success_report(base_k=43, reranked_k=90, oracle_k=92)))
    report = json.loads((tmp_path / "report.json").read_text())  # the page's figures against the file's
    write_report(report, tmp_path)
    page = _page(tmp_path)
    assert page.order.index("headline") < page.order.index("online"), "the headline comes before the tables"
    base, best, oracle = _arm(report, "base", 1), _arm(report, "reranked", 4), _arm(report, "oracle", 4)
    vs = next(c for c in report["online"]["vs_base"] if c["arm"] == "reranked")
    figs = page.figs
    assert list(figs) == ["base", "best", "oracle", "headroom", "p"]
    for key, row in (("base", base), ("best", best), ("oracle", oracle)):
        assert float(figs[key]["raw"]) == row["success_rate"]
        assert figs[key]["v"] == f"{pct(row['success_rate'])}%"
    assert figs["base"]["v"] == "43.0%" and figs["best"]["v"] == "90.0%" and figs["oracle"]["v"] == "92.0%"
    assert figs["base"]["d"] == f"95% CI [{pct(base['ci_low'])}%, {pct(base['ci_high'])}%]"
    assert figs["best"]["k"] == "Best: reranked-of-4" and figs["best"]["d"].startswith("+47.0 points")
    assert float(figs["headroom"]["raw"]) == report["online"]["headroom_captured"]["4"]
    assert figs["headroom"]["v"] == f"{100 * report['online']['headroom_captured']['4']:.0f}%" == "96%"
    assert float(figs["p"]["raw"]) == vs["mcnemar_p"] and figs["p"]["v"] == fmt_p(vs["mcnemar_p"])
    assert figs["p"]["d"] == f"McNemar {vs['mcnemar_test']} on success"
    assert page.level == "gain" and page.verdict == verdict(report).text
    assert page.verdict.startswith("Reranking of 4 raised success from 43.0% to 90.0% (paired McNemar p = ")

    md = (tmp_path / "report.md").read_text().splitlines()
    assert md[2] == f"**Verdict:** {verdict(report).text}"
    assert md[4].startswith("| Base success (N=1) | Best: reranked-of-4 | Oracle (best of 4) | Headroom captured |")
    assert md[6].startswith("| **43.0%** · 95% CI [")


def test_report_html_opens_with_the_headline_of_report_json_for_a_return_only_task(tmp_path):
    rng = np.random.default_rng(1)
    base = rng.normal(1500.0, 200.0, 20)
    report = _return_report(base, base + 300.0 + rng.normal(0, 50.0, 20))
    (tmp_path / "report.json").write_text(json.dumps(report))
    write_report(report, tmp_path)
    page = _page(tmp_path)
    b, best = _arm(report, "base", 1), _arm(report, "reranked", 8)
    vs = report["online"]["vs_base"][0]
    assert list(page.figs) == ["base", "best", "p"], "no success signal: no oracle, no headroom"
    assert page.figs["base"]["k"] == "Base mean return (N=1)"
    assert float(page.figs["base"]["raw"]) == b["mean_return"] and page.figs["base"]["v"] == fmt(b["mean_return"], 2)
    assert page.figs["base"]["d"] == f"95% CI [{fmt(b['return_ci_low'], 2)}, {fmt(b['return_ci_high'], 2)}]"
    assert float(page.figs["best"]["raw"]) == best["mean_return"] and page.figs["best"]["v"] == fmt(best["mean_return"], 2)
    assert page.figs["best"]["d"].startswith(f"{vs['return_difference']:+.2f}")
    assert float(page.figs["p"]["raw"]) == vs["return_diff_p"] and page.figs["p"]["d"] == "t-test on return"
    assert page.level == "gain" and page.verdict.startswith(
        f"Reranking of 8 raised the mean return from {fmt(b['mean_return'], 2)} to {fmt(best['mean_return'], 2)} "
        f"(paired t-test p = {fmt_p(vs['return_diff_p'])})"
    )
    assert "%" not in page.figs["base"]["v"]


def test_a_gated_critic_under_another_selector_is_not_said_to_have_executed_the_base():
    """The gate acts in the safe selector only: with the main arms argmax the critic's picks ran."""
    report = _success_report(base_k=40, reranked_k=85)
    report.update(gated_critics=["mc"], main_critic="mc", config={"selector": "argmax", "extra_selectors": []})
    v = verdict(report)
    assert "gated off" not in v.text and v.text.startswith("Reranking of 4 raised success from 40.0% to 85.0%")
    report["config"]["extra_selectors"] = [{"name": "safe", "kappa": 1.0}]
    assert "its safe arms executed the base's own draw" in verdict(report).text
    report["config"] = {"selector": "safe", "extra_selectors": []}
    assert verdict(report).text.startswith("Warning: the critic was gated off as untrusted")
