"""The 8051 against the Python reference, in four checks.

1. **Port, bit for bit.** The AKF outputs (r, u, a, var_r, Q scale, gating)
   equal the float32 re-run of the C's arithmetic with SDCC's float
   routines (:func:`~wingguard.mcu.ref32.akf_float32`, ``sdcc=True``)
   exactly, every cycle. Any porting slip (a wrong coefficient, a swapped
   operand, a branch on the wrong side) breaks this equality.
2. **Decisions.** Estimator validity, gating, guard mode and guard events
   are identical to the float64 Python reference, every cycle.
3. **Estimates, float32 against float64.** The differences come from
   float32 alone (check 1 rules out anything else). The weight layer's
   covariance has a smallest eigenvalue near 1e-7 of its trace, at
   float32's resolution, so the Q scale it sets is only good to a few
   hundredths in float32, and u and a inherit part of that (SDCC's
   truncating multiply and add make it a few times larger than IEEE
   float32 would). The bound is therefore stated against what the estimate
   is for, the reference's own error against the truth, over the same
   cycles: the RMS difference at most :data:`RMS_OF_RMSE` of the RMSE (a
   difference that small and uncorrelated with the error changes the RMSE
   by at most sqrt(1 + 0.1^2) - 1 = 0.5 %), and no single cycle's
   difference above :data:`MAX_OF_RMSE` of it.
4. **Commands and aids.** The guard, autopilot, mixing and radio aids
   against the Python blocks fed with the 8051's own estimates and the
   float32 inputs it receives (so neither the estimator's float32 drift
   nor the rounding of positions to float32 enters): |8051 - python| <=
   :data:`CMD_ABS` + :data:`CMD_REL` |python| (about a hundred float32
   ulps of the largest values; sinf, cosf and atan2f are SDCC's), modes
   and events identical. The radio aids' freshness may differ only where
   the leader frame's age is exactly the timeout: the float64 reference
   decides that tie by the rounding of k T - t_leader.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import Scenario
from .build import DEFAULT_MODEL, build_image
from .params import firmware_params
from .ref32 import akf_float32
from .reference import reference_run
from .sim import SimRun, run_on_s51
from .vectors import CycleVectors, make_vectors

__all__ = ["MAX_OF_RMSE", "RMS_OF_RMSE", "CMD_ABS", "CMD_REL", "Agreement", "compare", "check_agreement"]

MAX_OF_RMSE = 0.5
RMS_OF_RMSE = 0.10
CMD_ABS, CMD_REL = 2e-6, 2e-5
PORT_FIELDS = ("r", "u", "a", "var_r", "q_scale")
DECISIONS = ("valid", "rejected", "rejected_u", "mode", "event")
COMMANDS = ("v", "w", "vl", "vr", "dl", "dr", "aid_c", "aid_zu")


@dataclass
class Agreement:
    """The four checks' results (see the module docstring)."""

    name: str
    cycles: int
    port_mismatch: dict[str, int]            # cycles not bit-identical to the SDCC float32 re-run
    decision_mismatch: dict[str, list[int]]  # cycles whose decision differs from float64
    drift: dict[str, dict[str, float]]       # field -> max, rms, rmse_ref, rmse_8051, max_ratio, rms_ratio, ieee_max
    command_err: dict[str, float]            # field -> max of |d| / (CMD_ABS + CMD_REL |ref|)
    command_abs: dict[str, float]            # field -> max |d|
    command_decisions: dict[str, list[int]]
    aid_ties: list[int]
    events: list[tuple[int, int]] = field(default_factory=list)  # (cycle, event code) of the 8051

    @property
    def ok(self) -> bool:
        """All four checks pass."""
        return (not any(self.port_mismatch.values())
                and not any(self.decision_mismatch.values())
                and all(d["max_ratio"] <= MAX_OF_RMSE and d["rms_ratio"] <= RMS_OF_RMSE for d in self.drift.values())
                and all(v <= 1.0 for v in self.command_err.values())
                and not any(self.command_decisions.values()))

    def summary(self) -> str:
        """A readable report."""
        ok = lambda b: "ok" if b else "FAIL"
        out = [f"{self.name}: {self.cycles} cycles: {'PASS' if self.ok else 'FAIL'}",
               f"1. port, bit for bit vs SDCC-float32 re-run: "
               + ", ".join(f"{k} {ok(v == 0)}" + (f" ({v} cycles differ)" if v else "")
                           for k, v in self.port_mismatch.items()),
               f"2. decisions vs float64 reference: "
               + ", ".join(f"{k} {ok(not v)}" + (f" (cycles {v[:5]})" if v else "")
                           for k, v in self.decision_mismatch.items())
               + f"; events {self.events}",
               f"3. estimates vs float64 (limits: max <= {MAX_OF_RMSE:g}, rms <= {RMS_OF_RMSE:g} of the reference's RMSE):"]
        for k, d in self.drift.items():
            out.append(f"   {k:2s} max {d['max']:.3g}  rms {d['rms']:.3g}  (RMSE python {d['rmse_ref']:.4g}, "
                       f"8051 {d['rmse_8051']:.4g}; ratios "
                       f"{d['max_ratio']:.3f} / {d['rms_ratio']:.3f}) {ok(d['max_ratio'] <= MAX_OF_RMSE and d['rms_ratio'] <= RMS_OF_RMSE)}"
                       f"; IEEE float32 re-run max {d['ieee_max']:.3g}")
        out.append(f"4. commands and aids vs Python on the 8051's estimates (|d| <= {CMD_ABS:g} + {CMD_REL:g}|ref|): "
                   + ", ".join(f"{k} {self.command_abs[k]:.2g} {ok(v <= 1)}" for k, v in self.command_err.items())
                   + "; " + ", ".join(f"{k} {ok(not v)}" for k, v in self.command_decisions.items())
                   + (f"; aid freshness ties at cycles {self.aid_ties}" if self.aid_ties else ""))
        return "\n".join(out)


def compare(scn: Scenario, filter_name: str, vec: CycleVectors, run: SimRun, name: str = "") -> Agreement:
    """The four checks of the module docstring on one 8051 run."""
    params = firmware_params(scn, filter_name)
    o, n = run.outputs, len(vec)
    if not np.array_equal(o["k"], np.arange(n)):
        raise ValueError("the 8051 outputs are not one record per cycle, in order")
    # 1. port: bit for bit against the SDCC float32 re-run
    e32 = akf_float32(params, vec, sdcc=True)
    valid = e32["valid"].astype(bool)
    port = {}
    for k in PORT_FIELDS:
        sel = valid if k != "q_scale" else np.ones(n, bool)
        port[k] = int(np.sum(o[k][sel].view(np.int32) != e32[k][sel].view(np.int32)))
    port["valid"] = int(np.sum(o["valid"] != e32["valid"]))
    port["rejected"] = int(np.sum(o["rejected"] != e32["rejected"]))
    port["rejected_u"] = int(np.sum(o["rejected_u"] != e32["rejected_u"]))
    # 2. decisions against the float64 reference
    ref = reference_run(scn, vec, filter_name)
    decisions = {k: np.flatnonzero(o[k] != ref[k]).tolist() for k in DECISIONS}
    # 3. float32 drift of the estimates, against the reference's own error
    i32 = akf_float32(params, vec, sdcc=False)
    v = ref["valid"].astype(bool) & o["valid"].astype(bool)
    truth = {"r": vec.stream.r, "u": vec.stream.u, "a": vec.stream.a}
    drift = {}
    for k in ("r", "u", "a"):
        d = o[k][v].astype(float) - ref[k][v]
        rmse = float(np.sqrt(np.mean((ref[k][v] - truth[k][v]) ** 2)))
        mx, rms = float(np.abs(d).max()), float(np.sqrt(np.mean(d * d)))
        rmse_8051 = float(np.sqrt(np.mean((o[k][v].astype(float) - truth[k][v]) ** 2)))
        drift[k] = {"max": mx, "rms": rms, "rmse_ref": rmse, "rmse_8051": rmse_8051,
                    "max_ratio": mx / rmse, "rms_ratio": rms / rmse,
                    "ieee_max": float(np.abs(i32[k][v].astype(float) - ref[k][v]).max())}
    # 4. commands and aids against the Python blocks on the 8051's own estimates
    own = reference_run(scn, vec, filter_name, estimates=o, nav32=True)
    timeout_ms = int(params.defines["WG_AID_TIMEOUT_MS"].rstrip("L"))
    ties = [k for k in range(n) if vec.leader[k] is not None and vec.age_ms(k) == timeout_ms]
    fresh_ok = o["aid_fresh"] == own["aid_fresh"]
    fresh_ok[ties] = True
    cmd_dec = {k: np.flatnonzero(o[k] != own[k]).tolist() for k in ("mode", "event")}
    cmd_dec["aid_fresh"] = np.flatnonzero(~fresh_ok).tolist()
    both_fresh = o["aid_fresh"].astype(bool) & own["aid_fresh"].astype(bool)
    cmd_err, cmd_abs = {}, {}
    defs = params.defines
    commands = COMMANDS + (("aid_c_out",) if defs.get("WG_C_OUT") == "1" else ()) + \
        (("aid_ru",) if defs.get("WG_BEARING") == "1" else ())
    for k in commands:
        sel = both_fresh if k in ("aid_zu", "aid_ru") else (fresh_ok if k in ("aid_c", "aid_c_out") else np.ones(n, bool))
        if k in ("aid_c", "aid_c_out"):
            sel = sel.copy()
            sel[ties] = False
        d = np.abs(o[k][sel].astype(float) - own[k][sel])
        cmd_abs[k] = float(d.max()) if d.size else 0.0
        cmd_err[k] = float((d / (CMD_ABS + CMD_REL * np.abs(own[k][sel]))).max()) if d.size else 0.0
    events = [(int(k), int(o["event"][k])) for k in np.flatnonzero(o["event"])]
    return Agreement(name or f"{scn.name}/{filter_name}/seed {vec.stream.seed}", n, port, decisions, drift,
                     cmd_err, cmd_abs, cmd_dec, ties, events)


def check_agreement(scn: Scenario, filter_name: str, seed: int, cycles: int,
                    model: str = DEFAULT_MODEL) -> Agreement:
    """Build, run ``cycles`` cycles of the scenario stream on s51, and compare."""
    img = build_image(firmware_params(scn, filter_name), model=model)
    vec = make_vectors(scn, seed, cycles)
    return compare(scn, filter_name, vec, run_on_s51(img, vec))
