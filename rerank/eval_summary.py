"""What ``rerank-eval`` prints at the end: the arms' table, the paired comparisons, the pairing,
the offline and branched figures, the warnings, the verdict and the report's pages."""

from __future__ import annotations

from pathlib import Path


def _f(x, fmt: str = ".3f") -> str:
    return "n/a" if x is None else format(x, fmt)


def print_summary(report: dict, out: Path) -> None:
    on = report.get("online") or {}
    if on.get("arms"):
        succ = on.get("has_success", True)
        print(
            f"{'arm':<10}{'N':>4}"
            + (f"{'success':>10}{'95% CI':>18}" if succ else "")
            + f"{'return':>10}{'95% CI':>20}{'episodes':>10}"
        )
        for a in on["arms"]:
            line = f"{a['arm']:<10}{a['n']:>4}"
            if succ:
                line += f"{_f(a['success_rate']):>10}   [{_f(a['ci_low'])}, {_f(a['ci_high'])}]"
            line += f"{_f(a.get('mean_return'), '.2f'):>10}   [{_f(a.get('return_ci_low'), '.2f')}, {_f(a.get('return_ci_high'), '.2f')}]"
            print(line + f"{a['episodes']:>10}")
        print("returns are undiscounted episode returns; paired against base (same starts):")
        for c in on.get("vs_base", []):
            line = (
                f"  {c['arm']}@{c['n']}: return {c['return_difference']:+.3f} [{_f(c['return_diff_ci_low'])}, "
                f"{_f(c['return_diff_ci_high'])}]"
            )
            if succ:
                line += f", success {c['success_difference']:+.3f}, McNemar p {_f(c['mcnemar_p'], '.2g')}"
            print(line)
        for n, h in on.get("headroom_captured", {}).items():
            print(f"N={n}: headroom captured {_f(h, '.2f')}")
        pairing = on.get("pairing", {})
        if pairing:
            verdict = (
                "identical start states in every arm"
                if pairing["paired"]
                else f"START STATES DIFFER in episodes {pairing['mismatched_episodes'][:10]}: the comparison is not paired"
            )
            print(f"pairing: {verdict} ({pairing['checked_episodes']} episodes, {pairing['jobs']} arms and replicates)")
    off = report.get("offline") or {}
    if off:
        print(
            "offline: "
            + ", ".join(f"{k} {_f(off[k])}" for k in ("mse", "r2", "spearman", "kendall", "auroc", "ece", "soft_opc") if k in off)
        )
    br = report.get("branched") or {}
    if br and "top1_agreement" in br:
        print(
            f"branched ({br['informative_states']} informative of {br['states']} states"
            f"{', common noise' if br.get('common_noise') else ''}; "
            f"{br['close_candidate_states']} examined states had candidates within min_candidate_spread): "
            + ", ".join(
                f"{k} {_f(br[k])} [{_f(br[k + '_ci'][0])}, {_f(br[k + '_ci'][1])}]"
                for k in ("within_state_spearman", "top1_agreement", "regret_ratio")
            )
        )
    for line in report.get("warnings") or []:
        print(line)
    from rerank.headline import verdict
    from rerank.report import report_pages

    print(verdict(report).text)
    for page in report_pages(out):  # report.html first
        print(f"report: {page}")
