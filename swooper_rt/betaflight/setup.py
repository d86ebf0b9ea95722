"""What a Betaflight FC must be set up like for swooper-rt to fly it (docs/betaflight.md).

:func:`setup_problems` judges what :meth:`BetaflightLink.identify
<swooper_rt.betaflight.link.BetaflightLink.identify>` read: an ARM mode on the configured
AUX channel around ``arm_us`` (and not ``disarm_us``), the receiver the config names
(RX_MSP for ``msp``; a real receiver and the MSP OVERRIDE mode for ``msp_override``), the
config's rate profile (the encoder inverts exactly that one), and on the SITL its
accelerometer scale. The link refuses to start on any of them; ``swooper-rt fc info`` prints
them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Final

from swooper_rt.betaflight import msp
from swooper_rt.betaflight.msp import BoxId
from swooper_rt.betaflight.sitl import SITL_ACC_1G_LSB

if TYPE_CHECKING:
    from swooper_rt.config import FcDriverConfig, RateProfileConfig

RX_MSP_FEATURE_BIT: Final = 14


def setup_problems(
    info: Mapping[str, Any], cfg: FcDriverConfig, expected_rates: RateProfileConfig | None = None
) -> list[str]:
    """Reasons the identified FC must not be flown with this config (empty: fine)."""
    out: list[str] = []
    if info["arm_box_index"] is None:
        out.append("the FC reports no ARM mode")
    out += receiver_problems(info, cfg)
    out += arm_range_problems(info["mode_ranges"], cfg)
    out += rate_problems(info["rc_tuning"], expected_rates)
    if info["board"] == "SITL" and cfg.acc_1g_lsb != SITL_ACC_1G_LSB:
        out.append("the SITL's accelerometer reads 1 g = 256 LSB; set acc_1g_lsb: 256")
    return out


def receiver_problems(info: Mapping[str, Any], cfg: FcDriverConfig) -> list[str]:
    rx_msp = bool(info["features_mask"] >> RX_MSP_FEATURE_BIT & 1)
    if cfg.receiver == "msp" and not rx_msp:
        return ["receiver 'msp' needs feature RX_MSP (CLI: feature RX_MSP)"]
    if cfg.receiver == "msp_override":
        out = []
        if rx_msp:
            out.append("receiver 'msp_override' needs a real receiver, but RX_MSP is on")
        if info["override_box_index"] is None:
            out.append("receiver 'msp_override' needs the MSP OVERRIDE mode")
        return out
    return []


def arm_range_problems(ranges: Sequence[msp.ModeRange], cfg: FcDriverConfig) -> list[str]:
    aux = cfg.arm_channel - 4
    arm = [
        r
        for r in ranges
        if r.permanent_id == BoxId.ARM and r.aux_index == aux and r.start_step < r.end_step
    ]
    if not arm:
        return [f"no ARM mode range on AUX{aux + 1} (CLI: aux 0 0 {aux} 1700 2100 0 0)"]
    arms = any(r.start_us <= cfg.arm_us <= r.end_us for r in arm)
    disarms = not any(r.start_us <= cfg.disarm_us <= r.end_us for r in arm)
    if not (arms and disarms):
        return [
            f"ARM range on AUX{aux + 1} must contain arm_us {cfg.arm_us} "
            f"and not disarm_us {cfg.disarm_us}"
        ]
    return []


def rate_problems(tuning: msp.RcTuning, expected: RateProfileConfig | None) -> list[str]:
    if expected is None:
        return []
    diffs = [
        f"{k}: FC {v} != config {getattr(expected, k)}"
        for k, v in tuning.rate_profile_fields().items()
        if v != getattr(expected, k)
    ]
    return ["rate profile differs from config: " + "; ".join(diffs)] if diffs else []
