"""Measurement streams: what every estimator is fed, with the truth beside it.

A stream is one run's per-cycle record: the exact relative state, the range
measurement the firmware derived from the echo (NaN = none), and the
radio-aided inputs (known relative acceleration c and measured relative
speed zu, NaN = none). The filter benchmark scores every estimator on the
same stream, whether it came from the open-loop generator here or from a
recorded closed-loop run (:func:`load_stream`).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..acoustics import range_from_echo
from ..firmware import aids as _aids
from ..config import Scenario
from ..firmware.aids import LeaderLag, LeaderZOH, own_mean_accel, own_motion, radio_aids, refer_to_trigger, speed_variance
from ..radio.link import WingmanRadio
from .kinematic import StationKeeper
from .world import World

__all__ = ["Stream", "generate_stream", "load_stream", "STREAM_COLUMNS"]

STREAM_COLUMNS = ("t", "r_true", "u_true", "a_true", "z", "c", "zu", "maneuver")


@dataclass(frozen=True)
class Stream:
    """Per-cycle arrays of one run (NaN marks a missing value)."""

    name: str
    seed: int
    T: float  # s
    t: np.ndarray  # s
    r: np.ndarray  # m, truth
    u: np.ndarray  # m/s, truth
    a: np.ndarray  # m/s^2, truth
    z: np.ndarray  # m, range measurement
    c: np.ndarray  # m/s^2, known relative acceleration
    zu: np.ndarray  # m/s, radio-aided relative speed
    maneuver: np.ndarray  # leader maneuver flag (0 = cruise)
    c_imu: np.ndarray | None = None  # m/s^2, c with the wingman's own term from its accelerometer (None: no IMU)
    zu_var: np.ndarray | None = None  # (m/s)^2, the variance of zu the firmware assumes each step (None: speed_var)
    c_out: np.ndarray | None = None  # m/s^2, c at the trigger when it differs from the c held over the period (None: c)

    def __len__(self) -> int:
        return len(self.t)


def generate_stream(scn: Scenario, seed: int) -> Stream:
    """Run the plant with the truth-fed station keeper; record what the firmware would see."""
    world = World(scn, seed)
    keeper = StationKeeper(scn)
    radio = WingmanRadio()
    T, n = scn.period, int(round(scn.duration / scn.period))
    temp = scn.sensor.air_temperature
    tau, a_max = scn.robot.wheel_tau, scn.robot.max_wheel_accel
    cmd = 0.5 * (world.wingman.cmd_l + world.wingman.cmd_r)  # m/s, the targets acting until this read
    cols = {k: np.full(n, math.nan) for k in STREAM_COLUMNS}
    c_imu = np.full(n, math.nan)
    # the accelerometer (scn.imu) draws from its own generator, so adding it changed no other draw
    imu, rng_imu = scn.imu, np.random.default_rng([seed, 0x494D55])
    imu_sd = imu.noise_density / math.sqrt(2.0 * imu.window)  # m/s^2, mean of white noise over the window
    bias = imu.bias_std * rng_imu.standard_normal()
    last = None
    mode = scn.filter.leader_accel
    lag = (LeaderZOH(tau, T) if mode == "zoh-turn" else LeaderLag(tau, turn=mode == "lagged-turn")) if mode != "command" else None
    split = scn.filter.input_split and mode == "zoh-turn"
    own_mean = scn.filter.own_accel == "period-mean"
    c_out = np.full(n, math.nan) if (split or own_mean) else None
    bearing = scn.filter.speed_var_model == "bearing"
    pos_var = scn.radio.position_noise_std ** 2 + scn.robot.position_noise_std ** 2  # m^2, the two fixes of the bearing
    zu_var = np.full(n, math.nan) if bearing else None
    for k in range(n):
        t = k * T
        r, u, a, _ = world.truth()
        echo = world.ping()
        z = range_from_echo(echo, temp)
        for msg in radio.feed(world.uart_bytes(t + world.last_echo_time)):
            last = msg
            if lag is not None:
                lag.observe(msg.t, msg.accel_cmd, msg.heading)
        age = t - last.t if last else math.inf
        lead = lag.at(age) if (lag is not None and last is not None) else None
        if lead is not None and len(lead) == 4:  # LeaderZOH: (a now, dv, w, mean a over the period)
            lead, lead_mean = lead[:3], (lead[3], lead[1], lead[2])
            if split:
                lead, lead_now = lead_mean, lead
        vl, vr = world.encoders()
        # c is the acceleration now, under the targets in effect now (the new ones act from here on,
        # over the period the filter propagates next; the truth a is logged before they act)
        v_own, a_own = own_motion(0.5 * (vl + vr), cmd, 0.0, tau, a_max)
        v_left, v_right = keeper.command(world)
        cmd = 0.5 * (v_left + v_right)
        px, py = world.position()
        hd = world.heading()
        r_aid = z if z is not None else scn.desired_separation
        # filter.own_accel = "period-mean": the filter propagates with the own mean acceleration under the new
        # targets (the firmware knows it once it has set them; the filter uses it at the next prediction)
        a_prop = own_mean_accel(v_own, 0.5 * (vl + vr), cmd, 0.0, T, tau, a_max) if own_mean else a_own
        c, zu = radio_aids(last, age, hd, px, py, v_own, a_prop, r_aid, scn.filter.aid_timeout,
                           **({} if lead is None else {"lead": lead}))
        if split or own_mean:
            c_out[k] = _aids.radio_aids(last, age, hd, px, py, v_own, a_own, r_aid, scn.filter.aid_timeout,
                                        (lead_now if split else lead) if lead is not None else None)[0]
        if bearing:
            vt = _aids.radio_aids(last, age, hd, px, py, v_own, a_own, r_aid, scn.filter.aid_timeout, lead, True)[2]
            zu_var[k] = speed_variance(scn.filter.speed_var, pos_var, vt, r_aid)
        # the same c with the own term from the accelerometer (forward specific force on flat ground)
        a_imu = world.wingman.accel()[0] + bias + imu_sd * rng_imu.standard_normal()
        bias += imu.bias_walk * math.sqrt(T) * rng_imu.standard_normal()
        c_imu[k] = _aids.radio_aids(last, age, hd, px, py, v_own, a_imu,
                                    z if z is not None else scn.desired_separation, scn.filter.aid_timeout, lead)[0]
        if z is not None:
            # every filter shares this z, so it is referred back with the radio speed, not an estimate
            z = refer_to_trigger(z, world.last_echo_time, zu if zu is not None else 0.0)
        row = cols
        row["t"][k], row["r_true"][k], row["u_true"][k], row["a_true"][k] = t, r, u, a
        row["z"][k] = math.nan if z is None else z
        row["c"][k] = c
        row["zu"][k] = math.nan if zu is None else zu
        row["maneuver"][k] = world.autopilot.maneuver
        world.set_wheel_speeds(v_left, v_right)
        world.advance(T)
    return Stream(scn.name, seed, T, cols["t"], cols["r_true"], cols["u_true"], cols["a_true"],
                  cols["z"], cols["c"], cols["zu"], cols["maneuver"].astype(int), c_imu, zu_var, c_out)


def load_stream(path: Path, name: str | None = None, seed: int = -1) -> Stream:
    """Read a recorded run's time series (CSV with STREAM_COLUMNS) as a Stream."""
    path = Path(path)
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in STREAM_COLUMNS if c not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path}: missing columns {', '.join(missing)} (expected {', '.join(STREAM_COLUMNS)})")
        rows = list(reader)
    if len(rows) < 2:
        raise ValueError(f"{path}: fewer than two rows")
    data = {c: np.array([float(row[c]) if row[c] not in ("", "nan") else math.nan for row in rows]) for c in STREAM_COLUMNS}
    T = float(np.median(np.diff(data["t"])))
    return Stream(name or path.parent.name, seed, T, data["t"], data["r_true"], data["u_true"], data["a_true"],
                  data["z"], data["c"], data["zu"], data["maneuver"].astype(int))
