"""Scenario schema, TOML loading and configuration errors.

A scenario is one TOML file. Every section below maps to one block of the
system diagram (DESIGN.md section 1). Unknown keys, wrong types and
physically meaningless values are refused on load with a
:class:`ScenarioError` naming the file, the key and what was expected, so
nothing ever runs half-configured.
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator

__all__ = [
    "ScenarioError",
    "Scenario",
    "load_scenario",
    "list_scenarios",
    "resolve_scenario_path",
    "StrictSection",
    "validate_scenario",
    "parse_scenario",
    "MAX_CYCLES",
    "MAX_DURATION",
    "SearchConfig",
    "apply_search_point",
]


class ScenarioError(ValueError):
    """A scenario file is missing, unreadable or invalid."""


# -- one strictness mechanism for every section ------------------------------------------------
# Every section derives from StrictSection, so a field added later inherits all of this:
# * strict types: a bool is not a number, "120" is not a number, 1.0 is not an integer
#   (an integer is a valid float);
# * floats are finite: NaN and +-inf are refused wherever a float is accepted;
# * integers beyond +-2**53 and arrays nested deeper than MAX_DEPTH are refused before
#   validation, with the key that holds them (no 5,000-digit int, no RecursionError);
# * unknown keys are refused; sections are frozen.
MAX_DEPTH = 4  # nested arrays inside one key (outages = [[start, length], ...] needs 2)
MAX_INT = 2**53  # largest integer magnitude accepted anywhere
MAX_DURATION = 86_400.0  # s, one day
MAX_CYCLES = 200_000  # duration / period: 5.5 h at T = 0.1 s (27 float64 columns: 43 MB)
MAX_SPEED = 30.0  # m/s, as the wingman's radio plausibility check (radio.link.MAX_SPEED)
MAX_ACCEL = 30.0  # m/s^2, as radio.link.MAX_ACCEL


def _check_raw(value, key: str, depth: int = 0) -> None:
    """Refuse absurd raw input (huge ints, deep nesting) before pydantic sees it; iterative in depth."""
    if isinstance(value, bool):
        return
    if isinstance(value, int):
        if not -MAX_INT <= value <= MAX_INT:
            raise ValueError(f"{key}: integer of {value.bit_length()} bits is out of range "
                             f"(expected |value| <= 2**53)")
        return
    if isinstance(value, (list, tuple)):
        if depth >= MAX_DEPTH:
            raise ValueError(f"{key}: arrays nested more than {MAX_DEPTH} deep (expected a number or a flat array)")
        for i, v in enumerate(value):
            if not isinstance(v, dict):
                _check_raw(v, f"{key}[{i}]", depth + 1)


def _as_tuple(value):
    """TOML and JSON have arrays, not tuples: accept an array where a fixed-length tuple is declared."""
    return tuple(value) if isinstance(value, list) else value


AsTuple = BeforeValidator(_as_tuple)


class StrictSection(BaseModel):
    """Base of every scenario section: strict, finite, no unknown keys, frozen."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _raw_limits(cls, data):
        if isinstance(data, dict):
            for k, v in data.items():
                if not isinstance(v, dict):
                    _check_raw(v, str(k))
        return data


_Section = StrictSection  # the name the sections below were written with

PosFloat = Annotated[float, Field(gt=0.0)]
NonNegFloat = Annotated[float, Field(ge=0.0)]
Prob = Annotated[float, Field(ge=0.0, le=1.0)]
Seconds = Annotated[float, Field(ge=0.0, le=MAX_DURATION)]  # a time within the longest run


class RobotConfig(_Section):
    """Differential-drive robot (both agents share the model)."""

    wheel_base: PosFloat = 0.5  # m
    wheel_tau: PosFloat = 0.15  # s, first-order wheel speed lag
    max_wheel_speed: PosFloat = 3.0  # m/s
    max_wheel_accel: PosFloat = 4.0  # m/s^2
    encoder_noise_std: NonNegFloat = 0.02  # m/s, wheel odometry noise per wheel
    heading_noise_std: NonNegFloat = 0.01  # rad, heading sensor (IMU/compass) noise
    position_noise_std: NonNegFloat = 0.5  # m, own localization (GNSS) noise


class ImuConfig(_Section):
    """The wingman's MPU-6050-class accelerometer along its forward axis (the `*-imu` filter rows).

    Read once per cycle at the trigger as the mean of the samples over a short
    window; white noise of the given density (datasheet: 400 ug/sqrt(Hz) =
    3.9e-3 m/s^2/sqrt(Hz)) over ``window`` s, plus a bias drawn once per run
    and then a random walk.
    """

    noise_density: Annotated[float, Field(ge=0.0, le=1.0)] = 3.9e-3  # m/s^2/sqrt(Hz)
    window: Annotated[float, Field(gt=0.0, le=10.0)] = 0.02  # s averaged per reading
    bias_std: Annotated[float, Field(ge=0.0, le=10.0)] = 0.05  # m/s^2, initial bias (after boot calibration)
    bias_walk: Annotated[float, Field(ge=0.0, le=1.0)] = 1e-3  # m/s^2/sqrt(s), bias random walk


class MotorConfig(_Section):
    """L298N H-bridge and DC gear motor."""

    supply_voltage: PosFloat = 12.0  # V
    drop_voltage: NonNegFloat = 2.0  # V, bipolar output stage drop
    deadband_voltage: NonNegFloat = 0.6  # V, no motion below this
    speed_per_volt: PosFloat = 0.32  # m/s per V above the deadband

    @model_validator(mode="after")
    def _check(self) -> "MotorConfig":
        if self.drop_voltage >= self.supply_voltage:
            raise ValueError("drop_voltage must be below supply_voltage")
        if self.deadband_voltage >= self.supply_voltage - self.drop_voltage:
            raise ValueError("deadband_voltage must be below supply_voltage - drop_voltage")
        return self


ManeuverKind = Literal["brake", "stop", "accelerate", "turn", "scurve", "stop_and_go"]


class Maneuver(_Section):
    """One leader maneuver; between maneuvers the leader cruises.

    ``brake``: decelerate at ``decel`` to ``speed``, hold ``hold`` s, resume.
    ``stop``: decelerate at ``decel`` to 0, hold ``hold`` s, resume.
    ``accelerate``: accelerate at ``accel`` to ``speed``, hold ``hold`` s, resume.
    ``turn``: yaw at ``yaw_rate`` (signed) until ``angle`` (signed) is turned.
    ``scurve``: yaw rate ``yaw_rate * sin(2 pi t / period)`` for ``cycles``.
    ``stop_and_go``: ``cycles`` x (stop at ``decel``, hold, go at ``accel``).
    """

    kind: ManeuverKind
    at: Seconds  # s, start time
    decel: Annotated[float, Field(gt=0.0, le=MAX_ACCEL)] = 2.0  # m/s^2
    accel: Annotated[float, Field(gt=0.0, le=MAX_ACCEL)] = 1.0  # m/s^2
    speed: Annotated[float, Field(ge=0.0, le=MAX_SPEED)] = 0.0  # m/s, target speed of brake/accelerate
    hold: Seconds = 2.0  # s
    yaw_rate: Annotated[float, Field(ge=-10.0, le=10.0)] = 0.4  # rad/s (the robots manage 2 v_max / b)
    angle: Annotated[float, Field(ge=-2 * math.pi, le=2 * math.pi)] = math.pi / 2  # rad, at most one full turn
    period: Annotated[float, Field(ge=0.1, le=3600.0)] = 8.0  # s
    cycles: Annotated[int, Field(ge=1, le=1000)] = 1

    @model_validator(mode="after")
    def _check(self) -> "Maneuver":
        if self.kind == "turn" and self.yaw_rate == 0.0 and self.angle != 0.0:
            raise ValueError("a turn with yaw_rate 0 never ends (expected a nonzero yaw_rate)")
        return self


class LeaderConfig(_Section):
    """The leader's scripted path and speed profile."""

    cruise_speed: Annotated[float, Field(gt=0.0, le=MAX_SPEED)] = 2.0  # m/s
    cruise_accel: Annotated[float, Field(gt=0.0, le=MAX_ACCEL)] = 1.0  # m/s^2, used to regain cruise speed
    maneuvers: Annotated[list[Maneuver], Field(max_length=1000)] = Field(default_factory=list)


class SensorConfig(_Section):
    """HC-SR04-type ultrasonic ranger, by time of flight."""

    noise_var: Annotated[float, Field(gt=0.0, le=1e4)] = 1.0  # m^2, R
    air_temperature: Annotated[float, Field(ge=-50.0, le=70.0)] = 20.0  # degC (c = 331.3 + 0.606 T)
    timer_tick: Annotated[float, Field(ge=1e-9, le=1e-3)] = 1e-6  # s, echo timer resolution
    min_range: NonNegFloat = 0.02  # m
    max_range: Annotated[float, Field(gt=0.0, le=1000.0)] = 25.0  # m
    echo_timeout: Annotated[float, Field(gt=0.0, le=1.0)] = 0.095  # s, no echo after this
    cone_full_angle: Annotated[float, Field(gt=0.0, le=180.0)] = 30.0  # deg
    dropout_prob: Prob = 0.02  # missed echo with the leader in view
    outlier_prob: Prob = 0.01  # spurious echo
    outlier_min: NonNegFloat = 0.5  # m, spurious echo range, uniform
    outlier_max: Annotated[float, Field(gt=0.0, le=1000.0)] = 25.0  # m

    @model_validator(mode="after")
    def _check(self) -> "SensorConfig":
        if self.min_range >= self.max_range:
            raise ValueError("min_range must be below max_range")
        if self.outlier_min >= self.outlier_max:
            raise ValueError("outlier_min must be below outlier_max")
        return self


class RadioConfig(_Section):
    """XBee link: serialization, air time, access delay, bursty loss."""

    rate: Annotated[float, Field(gt=0.0, le=1000.0)] = 10.0  # Hz, leader broadcast rate
    baud: Literal[1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400] = 115200
    air_bitrate: Annotated[float, Field(ge=1000.0, le=1e9)] = 250_000.0  # bit/s, IEEE 802.15.4
    access_delay_max: Annotated[float, Field(ge=0.0, le=1.0)] = 0.008  # s, uniform CSMA-CA backoff
    p_good_to_bad: Prob = 0.02  # Gilbert-Elliott transition per frame
    p_bad_to_good: Prob = 0.3
    loss_good: Prob = 0.02  # frame loss probability in the good state
    loss_bad: Prob = 0.6  # frame loss probability in the bad state
    corrupt_prob: Prob = 0.005  # a delivered frame has one byte flipped
    speed_noise_std: Annotated[float, Field(ge=0.0, le=MAX_SPEED)] = 0.03  # m/s, leader speed sensor
    position_noise_std: Annotated[float, Field(ge=0.0, le=1000.0)] = 0.5  # m, leader localization (GNSS)
    outages: Annotated[list[Annotated[tuple[Seconds, Annotated[float, Field(gt=0.0, le=MAX_DURATION)]], AsTuple]],
                       Field(max_length=10_000)] = Field(default_factory=list)  # (start s, length s)


class FilterConfig(_Section):
    """The wingman's estimator and its parameters."""

    name: Annotated[str, Field(max_length=100)] = "akf-radio"  # a row of the filter benchmark
    q_diag: Annotated[tuple[Annotated[float, Field(ge=0.0, le=1e6)], Annotated[float, Field(ge=0.0, le=1e6)],
                            Annotated[float, Field(ge=0.0, le=1e6)]], AsTuple] = (0.1, 0.5, 0.2)  # paper's Q
    r: PosFloat | None = None  # m^2, assumed R; None = sensor noise_var
    gate_prob: Annotated[float, Field(gt=0.5, lt=1.0)] = 0.9999  # chi-square NIS gate
    order: Annotated[int, Field(ge=2, le=8)] = 3  # AKF weight layer order M
    xi_min: PosFloat = 1e-3  # AKF minimum MSE
    forgetting: Annotated[float, Field(gt=0.5, le=1.0)] = 0.95  # AKF lambda (1 = paper)
    s_min: PosFloat = 0.003  # AKF: Q scale in steady flight
    s_max: PosFloat = 1.0  # AKF: Q scale at full maneuver detection
    memory: PosFloat = 5.0  # s, AKF detector running-mean time constant
    rise: Annotated[float, Field(gt=1.0)] = 30.0  # AKF: detector ratio for s_max
    window: PosFloat = 3.0  # s, AKF detector smoothing window
    layer_states: Literal[1, 3] = 1  # AKF weight layer regresses r only (1) or [r, u, a] (3)
    tuned_q: PosFloat = 1.0  # m^2/s^5, white-jerk intensity of kf-tuned
    radio_q: PosFloat = 0.2  # m^2/s^5, white-jerk intensity of kf-radio
    radio_q_max: PosFloat = 5.0  # m^2/s^5, akf-radio: white-jerk Q at full maneuver detection
    radio_s_min: PosFloat = 0.03  # akf-radio: Q scale in steady flight (q = 0.15 m^2/s^5)
    imm_q: Annotated[tuple[PosFloat, PosFloat], AsTuple] = (0.01, 1.0)  # m^2/s^5, IMM quiet/maneuver models
    imm_switch: Annotated[float, Field(gt=0.0, lt=0.5)] = 0.05  # IMM model switch probability
    singer_tau_u: PosFloat = 8.0  # s, singer: relative speed relaxes to 0 with this time constant
    singer_tau_a: PosFloat = 0.7  # s, singer: relative acceleration relaxes to 0
    singer_q: PosFloat = 0.3  # m^2/s^5, singer: jerk intensity
    singer_q_max: PosFloat = 3.0  # m^2/s^5, akf-singer: jerk intensity at full maneuver detection
    singer_s_min: PosFloat = 0.3  # akf-singer: Q scale in steady flight (from benchmarks/akf_singer_study.py)
    speed_var: PosFloat = 0.01  # (m/s)^2, assumed variance of the radio-aided speed
    aid_timeout: PosFloat = 0.5  # s, radio data older than this is not used
    # the leader's acceleration in c (and over the speed's age): its broadcast command as is, or passed
    # through the wheel lag robot.wheel_tau, "lagged-turn" also with its yaw rate from successive broadcast
    # headings (heading extrapolated, normal acceleration in c) (firmware/aids.py: LeaderLag; not in the 8051 image)
    # "zoh-turn": the leader's speed reference stepped once per period at its stamps, as its autopilot flies it
    # (firmware/aids.py: LeaderZOH), with the turn
    leader_accel: Literal["command", "lagged", "lagged-turn", "zoh-turn"] = "command"
    # with "zoh-turn": propagate with the leader's mean acceleration over the period, report a-hat with its
    # acceleration at the trigger (the two differ by the sawtooth of its stepped speed reference)
    input_split: bool = False
    # with "zoh-turn": a leader frame stamped at the trigger (it arrives during the echo wait, so only in the closed
    # loop) gives the leader's acceleration before that stamp's own step, the truth at the trigger (firmware/aids.py:
    # LeaderZOH pre_step; docs/akf.md section 14); off: after it (~1.37 a_c where the truth is ~0.70 a_c)
    zoh_pre_step: bool = False
    # the radio-aided speed's variance: speed_var alone, or speed_var plus the bearing's share, which grows
    # with the transverse relative speed (firmware/aids.py: speed_variance; not in the 8051 image yet)
    speed_var_model: Literal["fixed", "bearing"] = "fixed"
    input_var: NonNegFloat = 0.0  # (m/s^2)^2, white error of the known input c: adds input_var G G' to Q (radio rows)
    range_walk: NonNegFloat = 0.0  # m^2 per step added to Q_rr, unscaled (radio rows): the correlated speed error's cost
    # the wingman's own term of the c the filter propagates with: its acceleration at the trigger (the shipped c),
    # or its mean over the period under the wheel targets set after the filter step ("period-mean"; set at the
    # step, applied at the next one's prediction; firmware/aids.py: own_mean_accel; docs/akf.md section 10.5)
    own_accel: Literal["trigger", "period-mean"] = "trigger"
    # the held input's error grows with its change: kappa (c_k - c_{k-1})^2 G G' added to the step's Q (radio rows;
    # 0: none): a leader that starts or ends a ramp makes the c held over that period wrong (docs/akf.md section 10.5)
    input_jump: NonNegFloat = 0.0
    # the own term of the c held over a period is noisier in the closed loop, where the encoders are read after the
    # echo wait and referred back over it, than in the open-loop streams the calibration was chosen on: the firmware
    # adds the excess variance (from robot.encoder_noise_std and the echo time) as v G G' at the next step (radio
    # rows; firmware/aids.py: own_accel_noise_excess; docs/akf.md section 14); off: none
    own_input_noise: bool = False
    # the reported a-hat adds c_out's own term to the filter's residual, and that term and the radio-aided speed share
    # one encoder reading: the firmware gives the filter their variance and covariance each cycle (from
    # robot.encoder_noise_std and the echo time), and the estimate's covariance adds what they make of a-hat's error:
    # "cross" its covariances with r-hat and u-hat only, "full" also a-hat's variance (var_a, the guard's) (radio rows;
    # estimation/kf.py: KalmanFilter._output_cov; docs/akf.md section 14); "none": P as it is
    own_output_noise: Literal["none", "cross", "full"] = "none"
    # (m/s^2)^2: while the radio aid is stale (no leader message within radio.timeout: c holds only the own
    # acceleration), the leader's acceleration is unknown: adds stale_input_var G G' to each step's P (radio rows;
    # 0: none). Without it a stop whose intent frame was lost is one the filter has no variance for
    # (docs/campaign.md, the boundary of the default's envelope)
    stale_input_var: NonNegFloat = 0.0
    # an echo timeout as the censored measurement "r > reach" (Tobit update, estimation/kf.py, and the
    # 8051's wg_akf.c); off unless a scenario sets it (paper does: docs/akf.md section 9)
    censor: bool = False
    # P(no echo | leader within reach); >= 1e-6: the update stops at |alpha| > 8, where ell < 1e-8 only then
    censor_dropout: Annotated[float, Field(ge=1e-6, lt=1.0)] = 0.02
    # the range-only rows (akf, akf-singer, singer, kf-tuned) take the wingman's own acceleration, which it knows
    # without the radio (its commands through the wheel lag, its encoders; filter.own_accel says which instant), as
    # their known input c, the leader's share left to the process noise (firmware/wingman.py; docs/akf.md section 15);
    # off: no input (the paper's range-only filter). Not in the 8051 image
    range_own_input: bool = False
    # (m/s^2)^2, with range_own_input: the leader's unknown acceleration as a white input, range_input_var G G' added
    # to every step's Q of those rows, unscaled (for a range-only filter the leader's input is always unknown, as
    # stale_input_var's is for a radio-aided one with the radio stale); 0: none
    range_input_var: NonNegFloat = 0.0

    @model_validator(mode="after")
    def _check(self) -> "FilterConfig":
        if self.range_input_var and not self.range_own_input:
            raise ValueError(f"range_input_var = {self.range_input_var:g} needs range_own_input = true "
                             "(it is the variance of the input the range-only rows then lack)")
        return self


class GuardConfig(_Section):
    """Anti-collision logic thresholds and failsafes."""

    r_safe: PosFloat = 10.0  # m
    r_warn: PosFloat = 12.0  # m
    min_dwell: NonNegFloat = 1.0  # s, minimum time in EVADE
    release_rate: Annotated[float, Field(ge=-MAX_SPEED, le=MAX_SPEED)] = 0.1  # m/s, u_hat at or above this is non-threatening (opening)
    release_margin: NonNegFloat = 0.5  # m, release needs r_hat > r_warn + release_margin
    range_timeout: PosFloat = 3.0  # s without a range measurement -> failsafe
    radio_timeout: PosFloat = 1.5  # s without a radio frame -> failsafe
    var_bound: PosFloat = 4.0  # m^2, P_rr above this -> failsafe
    trigger: Literal["threshold", "predictive", "probabilistic"] = "threshold"
    horizon: Annotated[float, Field(ge=0.0, le=60.0)] = 1.0  # s, predictive trigger look-ahead
    sigma_k: NonNegFloat = 0.0  # predictive trigger: margin in std devs
    # probabilistic trigger (docs/alerting.md): alert when P(true range < r_safe before the wingman stops) >= p_alert
    p_alert: Prob = 1e-5  # alert probability threshold, in (0, 0.5); chosen from the SOC sweep (docs/alerting.md)
    stop_share: Prob = 6.0 / 7.0  # share of control.evade_decel the rule counts on (3 of 3.5 m/s^2: wheel lag, odometry)
    stop_latency: NonNegFloat = 0.3  # s, alert to full braking (one period + wheel lag)
    age_q: NonNegFloat = 0.5  # m^2/s^5, white-jerk intensity of the leader over the radio aid's age
    sigma_model: NonNegFloat = 0.0  # m, std of the prediction error the filter's covariance does not hold
    track_settle: NonNegFloat = 1.0  # s after the first estimate before the rule is armed (r_safe until then)

    @model_validator(mode="after")
    def _check(self) -> "GuardConfig":
        if self.r_safe >= self.r_warn:
            raise ValueError(f"r_safe ({self.r_safe}) must be below r_warn ({self.r_warn})")
        if not 0.0 < self.p_alert < 0.5:
            raise ValueError(f"p_alert ({self.p_alert}) must be in (0, 0.5)")
        if self.stop_share <= 0.0:
            raise ValueError(f"stop_share ({self.stop_share}) must be above 0")
        return self


class ControlConfig(_Section):
    """Formation keeping (gentle) and evasion (full authority)."""

    formation_max_accel: PosFloat = 0.8  # m/s^2, speeding up to regain station
    formation_max_decel: PosFloat = 0.3  # m/s^2, comfortable braking
    formation_max_yaw_rate: PosFloat = 0.35  # rad/s
    kp_sep: NonNegFloat = 0.4  # 1/s, separation loop gain
    kd_sep: NonNegFloat = 0.8  # 1, relative speed gain
    k_heading: NonNegFloat = 1.2  # 1/s, heading loop gain
    evade_decel: PosFloat = 3.5  # m/s^2
    evade_heading_offset: Annotated[float, Field(ge=-math.pi / 2, le=math.pi / 2)] = 0.35  # rad, turn away from the leader's path
    evade_yaw_rate: PosFloat = 1.0  # rad/s
    failsafe_speed: NonNegFloat = 0.5  # m/s, slow-down target in failsafe
    # RECOVER (docs/outage.md): closing speed on the radio range while the ranger has lost the leader; 0 = no
    # recovery (FAILSAFE holds, as before)
    recover_closing: Annotated[float, Field(ge=0.0, le=MAX_SPEED)] = 2.0  # m/s


class FormationConfig(_Section):
    """The chain: a leader and N wingmen, wingman i keeping station behind agent i-1."""

    wingmen: Annotated[int, Field(ge=1, le=16)] = 1  # N; 1 = the paper's pair
    phase_spread: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0  # wingmen 2..N start their cycles at U[0, spread) T
    crosstalk: bool = True  # a wingman's ranger hears the predecessor's ping echoed by the agent ahead of it


# -- the falsifier's and importance sampler's search space ([search]) --------------------------

# shorthands for values inside the leader's maneuver list (as ``campaign --sweep`` has them)
SEARCH_MANEUVER_KEYS = {"leader.decel": ("brake", "stop", "stop_and_go"), "leader.brake_decel": ("brake", "stop")}
# one scheduled radio outage (start s, length s) appended to radio.outages; length 0 = no outage
SEARCH_OUTAGE_KEYS = ("radio.outage_start", "radio.outage_length")


class SearchConfig(_Section):
    """The declared space of ``wingguard falsify`` and ``wingguard campaign --importance``.

    ``ranges`` maps dotted scenario keys to ``[low, high]``: any numeric key
    (``sensor.noise_var``, ``radio.loss_good``, ``guard.r_warn``, ...), a
    maneuver field by index (``leader.maneuvers.0.at``), the shorthands
    ``leader.decel`` / ``leader.brake_decel`` (every brake/stop/stop_and_go,
    or brakes and stops only) and ``radio.outage_start`` with
    ``radio.outage_length`` (one extra outage; length 0 = none). The
    nominal distribution of the importance sampler is uniform on this box.
    Each key is checked on load by validating the scenario at both ends of
    its range.
    """

    ranges: dict[str, Annotated[tuple[float, float], AsTuple]] = Field(default_factory=dict)
    evasion_limit: PosFloat = 10.0  # s, second specification: every evasion ends within this

    @field_validator("ranges", mode="before")
    @classmethod
    def _flatten(cls, v):
        # unquoted dotted TOML keys (leader.decel = [..]) arrive as nested tables
        if not isinstance(v, dict):
            return v
        flat: dict = {}

        def walk(prefix: str, node: dict) -> None:
            for k, val in node.items():
                key = f"{prefix}.{k}" if prefix else str(k)
                if isinstance(val, dict):
                    walk(key, val)
                else:
                    flat[key] = val
        walk("", v)
        return flat

    @model_validator(mode="after")
    def _check(self) -> "SearchConfig":
        if not self.ranges:
            raise ValueError("ranges: at least one KEY = [low, high] is needed")
        for key, (lo, hi) in self.ranges.items():
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo >= hi:
                raise ValueError(f"ranges.{key}: expected [low, high] with low < high, got [{lo}, {hi}]")
        present = [k for k in SEARCH_OUTAGE_KEYS if k in self.ranges]
        if len(present) == 1:
            missing = next(k for k in SEARCH_OUTAGE_KEYS if k not in present)
            raise ValueError(f"ranges.{present[0]} needs ranges.{missing} too")
        return self

    @property
    def keys(self) -> list[str]:
        return list(self.ranges)


def _search_set(data: dict, key: str, value: float) -> None:
    """Set one search key in a scenario's dumped data (KeyError/TypeError: not a numeric key)."""
    if key in SEARCH_MANEUVER_KEYS:
        kinds = SEARCH_MANEUVER_KEYS[key]
        hits = [m for m in data["leader"]["maneuvers"] if m["kind"] in kinds]
        if not hits:
            raise KeyError(f"the scenario has no {'/'.join(kinds)} maneuver")
        for m in hits:
            m["decel"] = value
        return
    node = data
    parts = key.split(".")
    for part in parts[:-1]:
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise KeyError(f"no list element {part}")
            node = node[int(part)]
        elif isinstance(node, dict) and part in node:
            node = node[part]
        else:
            raise KeyError("unknown key")
    last = parts[-1]
    if not isinstance(node, dict) or last not in node:
        raise KeyError("unknown key")
    old = node[last]
    if isinstance(old, bool) or not isinstance(old, (int, float)):
        raise TypeError(f"not a numeric key (its value is {old!r})")
    node[last] = int(round(value)) if isinstance(old, int) else float(value)


def apply_search_point(scn: "Scenario", point: dict[str, float]) -> "Scenario":
    """The scenario at one point of its search space, validated, without its ``[search]`` table.

    Raises :class:`ScenarioError` naming the key for an unknown key or an invalid value.
    """
    data = scn.model_dump()
    data["search"] = None
    outage = [point.get(k) for k in SEARCH_OUTAGE_KEYS]
    for key, value in point.items():
        if key in SEARCH_OUTAGE_KEYS:
            continue
        try:
            _search_set(data, key, value)
        except (KeyError, TypeError) as exc:
            raise ScenarioError(f"{scn.name}: search.ranges.{key}: {exc.args[0]}") from None
    if outage[0] is not None and outage[1] is not None and outage[1] > 0:
        data["radio"]["outages"] = list(data["radio"]["outages"]) + [(float(outage[0]), float(outage[1]))]
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        shown = ", ".join(f"{k}={v:g}" for k, v in point.items())
        raise ScenarioError(_format_error(f"{scn.name} at {shown}", exc)) from None


class Scenario(_Section):
    """One complete scenario: timing, agents, sensor, radio, filter, logic."""

    name: Annotated[str, Field(min_length=1, max_length=200)]
    description: Annotated[str, Field(max_length=2000)] = ""
    duration: Annotated[float, Field(gt=0.0, le=MAX_DURATION)]  # s
    period: Annotated[float, Field(gt=0.0, le=10.0)] = 0.1  # s, T of the cyclic executive
    desired_separation: Annotated[float, Field(gt=0.0, le=1000.0)] = 15.0  # m
    runs: Annotated[int, Field(ge=1, le=100_000)] = 20  # default Monte Carlo runs
    robot: RobotConfig = RobotConfig()
    imu: ImuConfig = ImuConfig()
    motor: MotorConfig = MotorConfig()
    leader: LeaderConfig = LeaderConfig()
    sensor: SensorConfig = SensorConfig()
    radio: RadioConfig = RadioConfig()
    filter: FilterConfig = FilterConfig()
    guard: GuardConfig = GuardConfig()
    control: ControlConfig = ControlConfig()
    formation: FormationConfig = FormationConfig()
    search: SearchConfig | None = None  # falsifier / importance sampler space (optional)

    @model_validator(mode="after")
    def _check(self) -> "Scenario":
        if self.period >= self.duration:
            raise ValueError(f"period ({self.period}) must be below duration ({self.duration})")
        if self.duration / self.period > MAX_CYCLES:
            raise ValueError(f"duration / period = {self.duration / self.period:.0f} cycles exceeds {MAX_CYCLES} "
                             f"(duration {self.duration} s, period {self.period} s)")
        if self.period <= self.sensor.echo_timeout:
            raise ValueError(f"period ({self.period} s) must exceed sensor.echo_timeout ({self.sensor.echo_timeout} s): "
                             "the firmware waits up to the echo timeout in every cycle")
        if self.guard.r_warn >= self.desired_separation:
            raise ValueError("guard.r_warn must be below desired_separation")
        if self.radio.rate * self.period > 1.0 + 1e-9:
            raise ValueError(f"radio.rate ({self.radio.rate} Hz) must not exceed one frame per period")
        return self

    @field_validator("search", mode="after")
    @classmethod
    def _check_search(cls, sp: "SearchConfig | None", info: ValidationInfo) -> "SearchConfig | None":
        """Every [search] key exists and the scenario is valid at both ends of its range."""
        if sp is None:
            return sp
        try:
            base = Scenario.model_validate({k: v for k, v in info.data.items()})
        except ValidationError:
            return sp  # the scenario itself is invalid: that error is the one reported
        mid = {k: 0.5 * (lo + hi) for k, (lo, hi) in sp.ranges.items()}
        for key, (lo, hi) in sp.ranges.items():
            for end in (lo, hi):
                point = dict(mid) if key in SEARCH_OUTAGE_KEYS else {}
                point[key] = end
                try:
                    apply_search_point(base, point)
                except ScenarioError as exc:
                    why = str(exc).split(": ", 1)[1]
                    why = why.removeprefix(f"search.ranges.{key}: ")
                    raise ValueError(f"ranges.{key} = [{lo:g}, {hi:g}]: at {end:g}: {why}") from None
        return sp

    @property
    def filter_r(self) -> float:
        """Measurement variance assumed by the filter (m^2)."""
        return self.filter.r if self.filter.r is not None else self.sensor.noise_var

    def with_overrides(self, **dotted: object) -> "Scenario":
        """Return a copy with ``section.key=value`` overrides, validated again."""
        data = self.model_dump()
        for key, value in dotted.items():
            node = data
            parts = key.split(".")
            for part in parts[:-1]:
                node = node[part]
            node[parts[-1]] = value
        try:
            return Scenario.model_validate(data)
        except ValidationError as exc:
            raise ScenarioError(_format_error(f"<override of {self.name}>", exc)) from None


def _builtin_dir() -> Path:
    return Path(str(resources.files("wingguard") / "scenarios"))


def list_scenarios() -> dict[str, Path]:
    """Shipped scenarios by name."""
    return {p.stem: p for p in sorted(_builtin_dir().glob("*.toml"))}


def resolve_scenario_path(name_or_path: str | Path) -> Path:
    """A shipped scenario name, or a path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ScenarioError(f"{path}: no such scenario file")
        return path
    shipped = list_scenarios()
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    names = ", ".join(shipped) or "none"
    raise ScenarioError(f"{name_or_path}: not a file and not a shipped scenario (shipped: {names})")


def _format_error(source: str, exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        key = ".".join(str(p) for p in err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing":
            msg = "required key is missing"
        value = err.get("input")
        shown = ""
        if err["type"] not in ("missing", "extra_forbidden") and not isinstance(value, dict):
            r = repr(value) if not isinstance(value, int) or value.bit_length() < 64 else f"<{value.bit_length()}-bit int>"
            shown = f" (got {r if len(r) <= 60 else r[:57] + '...'})"
        parts.append(f"{key}: {msg}{shown}" if key else f"{msg}{shown}")
    return f"{source}: " + "; ".join(parts)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario by shipped name or path."""
    path = resolve_scenario_path(name_or_path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read ({exc.strerror})") from None
    return parse_scenario(data, str(path), default_name=path.stem)


def parse_scenario(data: bytes | str, source: str = "<scenario>", default_name: str = "scenario") -> Scenario:
    """Parse and validate the TOML text of a scenario; the only error is ScenarioError (one line)."""
    import re

    try:
        text = data.decode("utf-8") if isinstance(data, (bytes, bytearray)) else data
    except UnicodeDecodeError:
        raise ScenarioError(f"{source}: not UTF-8 text") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML ({exc})") from None
    except ValueError:  # an integer beyond Python's 4,300-digit conversion limit
        m = re.search(r"^\s*([\w.\"-]+)\s*=\s*[-+]?\d{4000,}", text, re.M)
        where = f"{m.group(1)} (line {text.count(chr(10), 0, m.start()) + 1})" if m else "a value"
        raise ScenarioError(f"{source}: {where}: integer too large (over 4,000 digits; expected |value| <= 2**53)") \
            from None
    except RecursionError:
        raise ScenarioError(f"{source}: not valid TOML (nested too deep)") from None
    raw.setdefault("name", default_name)
    return validate_scenario(raw, source)


def validate_scenario(data: dict, source: str = "<scenario>") -> Scenario:
    """Validate a scenario given as a dict (TOML's or JSON's types); ScenarioError names source and key."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: expected a table of scenario keys, got {type(data).__name__}")
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format_error(source, exc)) from None
    except RecursionError:
        raise ScenarioError(f"{source}: nested too deep") from None
