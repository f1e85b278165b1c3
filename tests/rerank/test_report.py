"""rerank.report: files written, PNGs readable, report.md carries the rows and numbers."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from rerank import metrics as M
from rerank.report import write_report

NS = (2, 4, 8, 16, 32)
PNGS = ("success_vs_n.png", "pred_vs_observed.png", "calibration.png", "ranking_example.png")


def _arm(arm: str, n: int, k: int, episodes: int, mean_return: float) -> dict:
    lo, hi = M.wilson_interval(k, episodes)
    return {
        "arm": arm,
        "n": n,
        "success_rate": k / episodes,
        "ci_low": lo,
        "ci_high": hi,
        "mean_return": mean_return,
        "return_ci_low": mean_return - 0.1,
        "return_ci_high": mean_return + 0.1,
        "mean_discounted_return": 0.9 * mean_return,
        "episodes": episodes,
    }


def synthetic_report(seed: int = 0) -> dict:
    """A report dict in the evaluation driver's schema, numbers computed with rerank.metrics."""
    rng = np.random.default_rng(seed)
    episodes = 200
    base_k = 84  # 42 %
    arms = [_arm("base", 1, base_k, episodes, 3.21)]
    headroom, mcnemar_p, vs_base = {}, {}, []
    for i, n in enumerate(NS):
        oracle_k = min(episodes, base_k + 20 * (i + 1))
        rerank_k = base_k + 12 * (i + 1)
        random_k = base_k + int(rng.integers(-6, 7))
        arms += [
            _arm("random", n, random_k, episodes, 3.2 + 0.01 * i),
            _arm("reranked", n, rerank_k, episodes, 3.5 + 0.1 * i),
            _arm("oracle", n, oracle_k, episodes, 4.0 + 0.1 * i),
        ]
        headroom[str(n)] = M.headroom_captured(rerank_k / episodes, base_k / episodes, oracle_k / episodes)
        a = np.zeros(episodes, bool)
        a[:base_k] = True
        b = np.zeros(episodes, bool)
        b[10 : 10 + rerank_k] = True
        mcnemar_p[str(n)] = M.mcnemar(a, b)["p_value"]
        diff = M.paired_difference(b.astype(float), a.astype(float))
        vs_base.append(
            {
                "arm": "reranked",
                "n": n,
                "episodes": episodes,
                "return_difference": diff["mean"],
                "return_diff_ci_low": diff["ci_low"],
                "return_diff_ci_high": diff["ci_high"],
                "return_diff_p": diff["p_value"],
                "success_difference": (rerank_k - base_k) / episodes,
                "mcnemar_p": mcnemar_p[str(n)],
                "mcnemar_test": M.mcnemar(a, b)["method"],
            }
        )

    observed = rng.normal(2.0, 1.0, 400)
    pred = observed + rng.normal(0.0, 0.5, 400)
    success = observed > 2.3
    prob = 1.0 / (1.0 + np.exp(-2.0 * (pred - 2.3)))
    curve = M.calibration_curve(prob, success, 10)
    truth = rng.uniform(0, 5, (20, 16))
    bpred = truth + rng.normal(0, 1.0, truth.shape)
    return {
        "config": {"task": "peg_insert", "critic": {"kind": "iql", "expectile": 0.8}, "seed": 0},
        "hashes": {"policy": "a1b2c3d4", "critic": "e5f6a7b8", "data": "0badc0de"},
        "online": {
            "variants": "unseen",
            "episodes": episodes,
            "arms": arms,
            "vs_base": vs_base,
            "headroom_captured": headroom,
            "mcnemar_p": mcnemar_p,
            "pairing": {"paired": True, "checked_episodes": episodes, "jobs": 11, "mismatched_episodes": []},
        },
        "offline": {
            "mse": M.mse(pred, observed),
            "r2": M.r2(pred, observed),
            "spearman": M.spearman(pred, observed),
            "kendall": M.kendall(pred, observed),
            "auroc": M.auroc(pred, success),
            "ece": M.ece(prob, success),
            "soft_opc": M.soft_opc(pred, success),
            "n_decisions": int(pred.size),
            "scatter": {"pred": pred[:200].tolist(), "observed": observed[:200].tolist()},
            "calibration": {k: np.asarray(v).tolist() for k, v in curve._asdict().items()},
        },
        "branched": {
            "within_state_spearman": M.within_state_spearman(bpred, truth),
            "top1_agreement": M.top1_agreement(bpred, truth),
            "regret_ratio": M.regret_ratio(bpred, truth),
            "top1_agreement_ci": [0.4, 0.8],
            "states": 20,
            "n": 16,
            "rollouts": 8,
            "informative_states": 17,
            "constant_truth_states": 3,
            "example": {"pred": bpred[0].tolist(), "truth": truth[0].tolist()},
        },
    }


def _table_rows(md: str) -> list[list[str]]:
    return [[c.strip() for c in line.strip().strip("|").split("|")] for line in md.splitlines() if line.startswith("|")]


def _check_png(path: Path) -> None:
    assert path.stat().st_size > 10_000, f"{path.name} is suspiciously small"
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 300
    assert img.std() > 0.05, f"{path.name} looks blank"


def test_write_report_full(tmp_path):
    report = synthetic_report()
    out = tmp_path / "nested" / "report"
    paths = write_report(report, out)
    assert [p.name for p in paths] == ["report.md", *PNGS, "report.html"]
    assert all(p.parent == out and p.exists() for p in paths)
    for p in paths[1:-1]:
        _check_png(p)

    md = (out / "report.md").read_text()
    rows = _table_rows(md)
    # every arm has a row: arm, N, success %, CI, return, its CI, discounted return, episodes
    for a in report["online"]["arms"]:
        expected = [
            a["arm"],
            str(a["n"]),
            f"{100 * a['success_rate']:.1f}",
            f"[{100 * a['ci_low']:.1f}, {100 * a['ci_high']:.1f}]",
        ]
        assert any(r[:4] == expected and r[7] == "200" for r in rows), expected
    # base: 84/200 = 42.0 %, Wilson [35.4, 48.9]
    assert ["base", "1", "42.0", "[35.4, 48.9]", "3.21", "[3.11, 3.31]", "2.889", "200"] in rows
    # headroom at N=16: reranked +48, oracle +80 episodes -> 48/80 = 60.0 %
    assert "N=16: 60.0%" in md
    assert "same simulator state" in md and "NOT a paired" not in md
    for c in report["online"]["vs_base"]:
        p = c["mcnemar_p"]
        shown = f"{p:.1e}" if p < 1e-3 else f"{p:.3f}"
        assert any(
            r[:2] == ["reranked", str(c["n"])]
            and r[4] == f"{100 * c['success_difference']:+.1f}"
            and r[5] == shown
            and r[6] == c["mcnemar_test"] == "chi2_cc"
            for r in rows
        )
    off = report["offline"]
    assert ["Success AUROC", f"{off['auroc']:.3f}"] in rows
    assert ["Decisions", "400"] in rows
    assert ["Top-1 agreement", f"{report['branched']['top1_agreement']:.3f} [0.400, 0.800]"] in rows
    assert ["Informative states (truth differs among candidates)", "17"] in rows
    assert ["Rollouts per candidate (R)", "8"] in rows
    for name in PNGS:
        assert f"]({name})" in md
    assert "e5f6a7b8" in md and '"expectile": 0.8' in md


def test_write_report_skips_missing_sections(tmp_path):
    report = synthetic_report()
    del report["branched"], report["config"]
    del report["offline"]["scatter"]
    del report["offline"]["kendall"]
    paths = write_report(report, tmp_path)
    assert [p.name for p in paths] == ["report.md", "success_vs_n.png", "calibration.png", "report.html"]
    md = (tmp_path / "report.md").read_text()
    assert "pred_vs_observed.png" not in md and "ranking_example" not in md
    assert "branched" not in md and "Kendall" not in md and "## Config" not in md
    assert "Spearman" in md


def test_write_report_empty_and_nan(tmp_path):
    paths = write_report({}, tmp_path / "empty")
    assert [p.name for p in paths] == ["report.md", "report.html"]
    report = {
        "online": {"arms": [_arm("base", 1, 0, 10, 0.0)], "headroom_captured": {"4": math.nan}, "mcnemar_p": {"4": 1.0}},
        "offline": {"r2": math.nan, "mse": 1.2e-5},
    }
    paths = write_report(report, tmp_path / "nan")
    md = paths[0].read_text()
    rows = _table_rows(md)
    assert ["base", "1", "0.0", "[0.0, 27.8]", "0.00", "[-0.10, 0.10]", "0.000", "10"] in rows
    assert "N=4: n/a." in md
    assert ["R²", "n/a"] in rows and ["MSE (pred vs observed return)", "1.20e-05"] in rows
    _check_png(paths[1])


def test_write_report_rejects_malformed(tmp_path):
    bad = synthetic_report()
    bad["offline"]["scatter"]["pred"] = [1.0, 2.0]
    with pytest.raises(ValueError, match="equal lengths"):
        write_report(bad, tmp_path)
    with pytest.raises(ValueError, match="'arm' and 'n'"):
        write_report({"online": {"arms": [{"success_rate": 0.5}]}}, tmp_path)
    with pytest.raises(ValueError, match="must be a dict"):
        write_report({"offline": [1, 2]}, tmp_path)


def test_render_preview(tmp_path):
    """The preview a person opens (REPORT_PREVIEW_DIR to keep it somewhere; by default the test's own
    folder, so that two runs at once never share one): exactly the six files, each written by this
    run (a stale preview left in the folder does not count), every plot a readable, non-blank image
    that report.md links and report.html shows, and the verdict both pages open with."""
    out = Path(os.environ["REPORT_PREVIEW_DIR"]) if os.environ.get("REPORT_PREVIEW_DIR") else tmp_path / "report_preview"
    out.mkdir(parents=True, exist_ok=True)
    for name in ("report.md", *PNGS, "report.html"):  # what an earlier preview left: must be replaced
        (out / name).write_bytes(b"stale")
    paths = write_report(synthetic_report(), out)
    print(f"report preview: {out}")
    assert [p.name for p in paths] == ["report.md", *PNGS, "report.html"]
    assert all(p.parent == out and p.read_bytes() != b"stale" for p in paths)
    md = (out / "report.md").read_text()
    html = (out / "report.html").read_text()
    for name in PNGS:
        _check_png(out / name)
        assert f"]({name})" in md, f"report.md does not show {name}"
        assert f'src="{name}"' in html, f"report.html does not show {name}"
    # the synthetic report's headline: base 84/200, reranked-of-32 144/200, oracle 184/200 -> 30/50 of the headroom
    verdict = "Reranking of 32 raised success from 42.0% to 72.0%"
    assert md.splitlines()[2].startswith(f"**Verdict:** {verdict}") and "capturing 60% of the oracle's headroom" in md
    assert verdict in html


def test_a_within_state_warning_heads_both_pages(tmp_path):
    warning = "WARNING: critic mc does not rank candidates at one state better than random (regret ratio 1.43 [0.78, 2.07])"
    write_report({"warnings": [warning]}, tmp_path)
    md = (tmp_path / "report.md").read_text().splitlines()
    assert md[2] == f"> **{warning}**"  # right under the title, before any table
    assert warning in (tmp_path / "report.html").read_text()
