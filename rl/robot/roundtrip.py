"""The FK/DIK round-trip check of the pose contract.

    a12 -FK-> p16 -DIK(p16, q12)-> â12 -FK-> p̂16

Per arm: position error ``‖x − x̂‖`` in metres and orientation error ``2 acos(|<q, q̂>|)`` in
degrees, summarised as median, P95, P99, P99.9 and max (the seed's table).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from rl.robot.dik import DifferentialIK
from rl.robot.kinematics import DualArmKinematics
from rl.robot.pose import quat_angle

QUANTILES = {"median": 0.5, "p95": 0.95, "p99": 0.99, "p999": 0.999}


def summarise(errors: torch.Tensor) -> dict[str, float]:
    """Median, P95, P99, P99.9 and max of a 1-D error tensor (NaNs excluded; counted elsewhere)."""
    x = errors[torch.isfinite(errors)].to(torch.float64)
    if x.numel() == 0:
        return {k: float("nan") for k in (*QUANTILES, "max")}
    qs = torch.quantile(x, torch.tensor(list(QUANTILES.values()), dtype=torch.float64))
    out = {k: float(v) for k, v in zip(QUANTILES, qs)}
    out["max"] = float(x.max())
    return out


@dataclass
class RoundTripResult:
    position_m: torch.Tensor  # [N * 2] per arm sample
    orientation_deg: torch.Tensor  # [N * 2]
    nan_count: int
    seconds: float  # DIK time only

    def report(self) -> dict:
        n = self.position_m.numel() // 2
        return {
            "samples": n,
            "arm_samples": self.position_m.numel(),
            "position_m": summarise(self.position_m),
            "orientation_deg": summarise(self.orientation_deg),
            "nan_count": self.nan_count,
            "targets_per_s": n / self.seconds if self.seconds > 0 else float("inf"),
        }


def roundtrip(
    kin: DualArmKinematics, ik: DifferentialIK, current: torch.Tensor, commanded: torch.Tensor, batch_size: int = 8192
) -> RoundTripResult:
    """Run the round trip for joint pairs ``current [N, 12]`` (state) and ``commanded [N, 12]`` (action)."""
    if current.shape != commanded.shape or current.shape[-1] != 12 or current.dim() != 2:
        raise ValueError(
            f"need current and commanded joints of equal shape [N, 12]; got {tuple(current.shape)}, {tuple(commanded.shape)}"
        )
    pos_err, rot_err, seconds, nan_count = [], [], 0.0, 0
    for start in range(0, current.shape[0], batch_size):
        q = current[start : start + batch_size].to(torch.float64)
        a = commanded[start : start + batch_size].to(torch.float64)
        p = kin.fk(a)
        t0 = time.perf_counter()
        a_hat = ik.solve(p, q).joints
        seconds += time.perf_counter() - t0
        nan_count += int(torch.isnan(a_hat).any(-1).sum())
        p_hat = kin.fk(a_hat)
        for arm in range(2):
            o = 8 * arm
            pos_err.append((p[:, o : o + 3] - p_hat[:, o : o + 3]).norm(dim=-1))
            rot_err.append(torch.rad2deg(quat_angle(p[:, o + 3 : o + 7], p_hat[:, o + 3 : o + 7])))
    return RoundTripResult(torch.cat(pos_err), torch.cat(rot_err), nan_count, seconds)


def random_joint_pairs(
    kin: DualArmKinematics, n: int, seed: int = 0, max_delta: float = 0.1
) -> tuple[torch.Tensor, torch.Tensor]:
    """``q`` uniform within limits, ``a = clip(q + d)`` with ``d`` uniform in ±max_delta rad on arm joints."""
    g = torch.Generator().manual_seed(seed)
    lo, hi = kin.lower, kin.upper
    q = lo + (hi - lo) * torch.rand(n, 12, generator=g, dtype=torch.float64)
    d = (torch.rand(n, 12, generator=g, dtype=torch.float64) * 2 - 1) * max_delta
    d[:, [5, 11]] = 0.0  # grippers pass straight through DIK; perturbing them tests nothing
    return q, torch.clamp(q + d, lo, hi)


def format_table(report: dict) -> str:
    """The seed-style table: error type, statistic, value."""
    lines = [
        f"FK/DIK round trip: {report['samples']} samples ({report.get('arm_samples', 2 * report['samples'])} arm samples)",
        f"{'error':<18}{'statistic':<10}{'value':>12}",
    ]
    for key, label in (("position_m", "position (m)"), ("orientation_deg", "orientation (deg)")):
        for stat in ("median", "p95", "p99", "p999", "max"):
            lines.append(f"{label:<18}{stat:<10}{report[key][stat]:>12.3e}")
            label = ""
    lines.append(f"{'nan count':<28}{report['nan_count']:>12d}")
    lines.append(f"{'DIK targets/s':<28}{report['targets_per_s']:>12.0f}")
    return "\n".join(lines)
