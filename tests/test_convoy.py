"""A chain of wingmen: the pair unchanged, the shared channel, cross-talk, per-link results."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from wingguard.cli import main
from wingguard.config import ScenarioError, load_scenario
from wingguard.radio.channel import SharedChannel
from wingguard.radio.xbee import transmit_request_frame
from wingguard.sim.runner import run_closed_loop
from wingguard.sim.summary import summarize

GOLDEN = Path(__file__).parent / "golden" / "pair_summaries.json"


@pytest.mark.slow
def test_the_pair_is_unchanged_by_the_chain_machinery():
    """The pair's summaries, a regression golden for the machinery a pair shares with a chain.

    The chain (shared loop, SharedChannel, event-driven periods, lazy robots) was first checked equal,
    column for column, to commit ac86e71 (and to ac86e71 + payload v2); the file was re-recorded once
    since, when the world clock was snapped to k T at period ends (a deliberate change of results).
    """
    golden = json.loads(GOLDEN.read_text())
    for key in ("paper-0-True", "paper-1-False", "bench-2-True"):
        name, seed, guard = key.split("-")
        s = summarize(run_closed_loop(load_scenario(name), int(seed), guard_enabled=guard == "True", duration=60.0))
        assert "deadline_overruns" not in s  # the host's clock: host_timing()
        assert s.pop("backend") == "inprocess"
        assert s == golden[key], key


def _channel(cfg, n_nodes):
    rngs = {(j, i): np.random.default_rng(10 * j + i) for j in range(n_nodes) for i in range(1, n_nodes) if i != j}
    return SharedChannel(cfg, rngs, [100 + i for i in range(n_nodes)])


def test_two_frames_overlapping_on_the_air_are_both_lost():
    cfg = load_scenario("paper").radio.model_copy(update={"access_delay_max": 0.0, "loss_good": 0.0,
                                                          "p_good_to_bad": 0.0, "corrupt_prob": 0.0})
    ch = _channel(cfg, 3)
    ch.send(1.0, b"a" * 29, tx=0)
    ch.send(1.0, b"b" * 29, tx=1)  # same instant, same UART time: the air times coincide
    assert ch.collisions == 2
    assert ch.receive(2.0, 2) == b"" and ch.receive(2.0, 1) == b""
    # 20 ms apart: the second finds the air free again (a 52-byte air frame takes 1.7 ms at 250 kbit/s)
    ch.send(3.0, b"c" * 29, tx=0)
    ch.send(3.02, b"d" * 29, tx=1)
    assert ch.collisions == 2
    got = ch.receive(4.0, 2)
    assert b"c" * 29 in got and b"d" * 29 in got
    assert b"c" * 29 in ch.receive(4.0, 1)  # node 1 hears node 0, not itself


def test_carrier_sense_defers_a_frame_that_finds_the_air_busy():
    cfg = load_scenario("paper").radio.model_copy(update={"access_delay_max": 0.0, "loss_good": 0.0,
                                                          "p_good_to_bad": 0.0, "corrupt_prob": 0.0})
    ch = _channel(cfg, 3)
    ch.send(1.0, b"a" * 29, tx=0)
    first = ch._air[-1]
    # node 1's UART finishes while node 0's frame is on the air: it waits for the end, no collision
    n_tx = len(transmit_request_frame(b"b" * 29, 0))
    t1 = first[0] + 0.5 * (first[1] - first[0]) - n_tx * 10 / cfg.baud
    ch.send(t1, b"b" * 29, tx=1)
    assert ch.collisions == 0
    assert ch._air[-1][0] == pytest.approx(first[1])


def test_a_chain_reports_every_link_and_names_agents(tmp_path, capsys):
    assert main(["run", "convoy", "--seed", "1", "--wingmen", "3", "--duration", "30", "--out",
                 str(tmp_path / "c")]) == 0
    wrote = capsys.readouterr().out.strip().splitlines()[-1]  # the closing line names every file in the directory
    listed = set(wrote.split("(", 1)[1].rstrip(")").split(", "))
    assert listed == {p.name for p in (tmp_path / "c").iterdir() if not p.name.startswith(".")}
    assert "chain_separation.png" in listed
    s = json.loads((tmp_path / "c" / "summary.json").read_text())
    pairs = s["pairs"]
    assert [p["link"] for p in pairs] == [1, 2, 3] and len(s["agents"]) == 3
    assert s["min_separation"] == min(p["min_separation"] for p in pairs)
    assert s["breaches"] == sum(p["breaches"] for p in pairs)
    gains = [b["peak_spacing_error"] / a["peak_spacing_error"] for a, b in zip(pairs, pairs[1:])]
    assert s["string_gain"] == pytest.approx(max(gains), abs=1e-4)
    log = (tmp_path / "c" / "events.log").read_text().splitlines()[1:]
    assert log and all(line.startswith("wingman ") for line in log)
    times = [float(line.split("t=")[1].split("s")[0]) for line in log]
    assert times == sorted(times)
    assert (tmp_path / "c" / "chain_separation.png").stat().st_size > 10_000
    # phases: wingman 1 keeps the pair's 0, the others lie in [0, T)
    phases = [a["phase"] for a in s["agents"]]
    assert phases[0] == 0.0 and all(0.0 <= p < 0.1 for p in phases)


def test_crosstalk_arrival_is_the_predecessors_echo_path():
    """Hand check of the geometry: wingman 2 triggers 60 ms after wingman 1; the echo of wingman 1's
    ping off the leader travels r(L, W1) + r(L, W2) = 15 + 30 m and arrives 45/c - 0.060 s after the trigger."""
    from wingguard.sim.world import World

    scn = load_scenario("convoy").with_overrides(**{"formation.wingmen": 2, "sensor.dropout_prob": 0.0,
                                                    "sensor.outlier_prob": 0.0})
    w = World(scn, 0)
    w.ping(1)
    w.advance(0.060)
    w._sync(1, 2)  # a chain integrates its wingmen lazily: bring them to now before placing them
    w.leader.x, w.wingmen[0].x, w.wingmen[1].x = 30.0, 15.0, 0.0  # the geometry for the hand value
    w._last_ping[1] = (w.t - 0.060, 15.0)
    echo = w.ping(2)
    c = w.sensor.speed_of_sound
    assert w.crosstalk_echoes[2] == 1
    assert echo.echo_time == pytest.approx(45.0 / c - 0.060, abs=2e-6)


def test_bad_chain_sizes_are_refused(tmp_path, capsys):
    bad = tmp_path / "big.toml"
    bad.write_text('name = "big"\nduration = 10.0\n[formation]\nwingmen = 17\n')
    with pytest.raises(ScenarioError, match="formation.wingmen"):
        load_scenario(bad)
    assert main(["hil", "paper", "--wingmen", "2", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "--wingmen 2" in err and "Traceback" not in err


def test_firmware_predicts_the_predecessors_echoed_ping():
    """Hand check of the firmware's cross-talk prediction on the geometry above: wingman 1 pings at t_p, its echo
    off the leader 15 m ahead comes back at t_p + 30/c (its broadcast's stamp); wingman 2 (15 m behind it)
    triggers at t_p + 0.060, so that sound reaches it 45/c - 0.060 s after its trigger: an echo of
    22.5 - 0.030 c = 12.20 m at 20 degC (c = 331.3 + 0.606 * 20 m/s), 2.8 m early. That echo is refused as masked, a true one is not."""
    from wingguard.acoustics import speed_of_sound
    from wingguard.firmware.wingman import WingmanFirmware

    scn = load_scenario("convoy").with_overrides(**{"formation.wingmen": 2})
    fw = WingmanFirmware(scn, None, None, None, None, None, agent=2)
    c = speed_of_sound(20.0)
    t_p = 3.0
    stamp, t = t_p + 30.0 / c, t_p + 0.060
    z_x = 0.5 * c * (45.0 / c - 0.060)
    assert z_x == pytest.approx(12.20, abs=0.01)
    assert fw._masked(z_x, 15.0, stamp, t) and fw._masked(z_x + 0.5, 15.0, stamp, t)
    assert not fw._masked(15.0, 15.0, stamp, t) and not fw._masked(14.2, 15.0, stamp, t)
    # the same stamp a period older says the same (the predecessor pings every period)
    assert fw._masked(z_x, 15.0, stamp - scn.period, t)
    # locked: wingman 2 triggers 6 ms after wingman 1, the echoed ping comes after its true echo: nothing refused
    assert not fw._masked(15.0, 15.0, stamp, t_p + 0.006) and not fw._masked(12.2, 15.0, stamp, t_p + 0.006)


def test_a_wingman_does_not_start_its_track_on_the_predecessors_ping():
    """convoy seed 64 (probabilistic trigger): wingman 4's first echoes were its predecessor's ping echoed
    (10.1-11.0 m, the same every cycle, with 15 m true); its track started on them and it evaded at 1.25 s
    (commit 13af122). Now those echoes are refused as masked and it does not evade at start-up."""
    scn = load_scenario("convoy").with_overrides(**{"guard.trigger": "probabilistic"})
    rec = run_closed_loop(scn, 64, duration=4.0)
    s = summarize(rec)
    link4 = s["pairs"][3]
    assert link4["evasions"] == [] and link4["min_separation"] > 14.0
    assert s["agents"][3]["stats"]["echoes_masked"] > 0
    r_hat, r_true = rec.chain[3].data["r_hat"], rec.chain[3].data["r_true"]
    ok = np.isfinite(r_hat)
    assert np.max(np.abs(r_hat[ok] - r_true[ok])) < 2.0  # never locked on the 4-5 m early echo


_SPY_ADVANCE = r"""
import json
from wingguard.config import load_scenario
from wingguard.plant.robot import DiffDriveRobot
from wingguard.sim.runner import run_closed_loop
pieces = []
real = DiffDriveRobot.advance
def spy(self, dt, substeps=4):
    pieces.append((dt, substeps))
    return real(self, dt, substeps)
DiffDriveRobot.advance = spy
run_closed_loop(load_scenario("convoy").with_overrides(**{"formation.wingmen": 3}), 2, duration=20.0)
print(json.dumps(pieces))
"""


def test_a_chains_robots_take_no_sub_step_longer_than_the_pairs():
    """Every integration piece of a chain (any length, between events) is cut into sub-steps <= T/4, the pair's."""
    import json
    import os
    import subprocess
    import sys

    # a spy on DiffDriveRobot.advance sees the calls only from the Python source (compiled callers call the
    # compiled method directly): the run is made from source, which computes the same pieces (tests/test_compiled.py)
    out = subprocess.run([sys.executable, "-c", _SPY_ADVANCE], env={**os.environ, "WINGGUARD_PURE": "1"},
                         capture_output=True, text=True, check=True)
    pieces = json.loads(out.stdout)
    scn = load_scenario("convoy")
    dts = np.array([d for d, _ in pieces])
    steps = np.array([k for _, k in pieces])
    assert len(pieces) > 1000 and dts.max() > scn.period  # a late event: a piece longer than a period too
    assert np.all(dts / steps <= scn.period / 4 + 1e-12)
    # and no more sub-steps than that takes: a piece of up to T/4 in one, the pair's full period in four
    assert np.all(steps == 1 + np.floor(dts * 4 / scn.period))


def test_a_chain_robot_moved_in_pieces_follows_a_fine_integration():
    """A wingman braking and turning, moved in the chain's uneven pieces, against 0.1 ms Euler steps of the same ODE.

    The reference is the model's differential equation (clipped first-order wheel lag, unicycle pose)
    integrated independently with steps 250 times shorter; the chain's error must stay near the pair's own
    (the same manoeuvre advanced a period at a time in 4 sub-steps: both are O(h) in the heading, h <= T/4),
    where one sub-step a piece (up to a period long) is several times worse.
    """
    from wingguard.plant.robot import DiffDriveRobot

    scn = load_scenario("convoy")
    cfg, T = scn.robot, scn.period
    rng = np.random.default_rng(5)
    cuts = np.sort(rng.uniform(0.0, 6.0, 300))  # uneven event times, ~20 ms apart on average
    events = np.concatenate([cuts, np.arange(0.0, 6.0 + T / 2, T)])

    def commands(t):
        return (1.0, 1.2) if t < 2.0 else ((0.2, 0.0) if t < 4.0 else (1.5, 1.5))

    def reference():
        vl = vr = 1.5
        x = y = th = 0.0
        h = 1e-4
        for k in range(int(round(6.0 / h))):
            cl, cr = commands(k * h)
            al = max(-cfg.max_wheel_accel, min(cfg.max_wheel_accel, (cl - vl) / cfg.wheel_tau))
            ar = max(-cfg.max_wheel_accel, min(cfg.max_wheel_accel, (cr - vr) / cfg.wheel_tau))
            v, w = 0.5 * (vl + vr), (vr - vl) / cfg.wheel_base
            x += v * math.cos(th) * h
            y += v * math.sin(th) * h
            th += w * h
            vl += al * h
            vr += ar * h
        return np.array([x, y, th])

    def moved(times, substeps):
        rob = DiffDriveRobot(cfg, speed=1.5)
        t = 0.0
        for stop in times:
            if stop > t:
                rob.command(*commands(t))
                dt = stop - t
                rob.advance(dt, substeps(dt))
                t = stop
        return np.array([rob.x, rob.y, rob.theta])

    want = reference()
    chain = moved(np.unique(np.append(events, 6.0)), lambda dt: 1 + int(dt * 4 / T))
    pair = moved(np.arange(T, 6.0 + T / 2, T), lambda dt: 4)
    coarse = moved(np.unique(np.append(events, 6.0)), lambda dt: 1)
    err = {name: np.abs(got - want) for name, got in (("chain", chain), ("pair", pair), ("coarse", coarse))}
    assert err["chain"].max() <= 1.1 * err["pair"].max()
    assert err["coarse"].max() > 2.0 * err["pair"].max()  # the test can tell a coarser rule
