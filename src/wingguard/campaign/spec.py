"""What a campaign runs: parameter points from sweeps, and the run keys.

A sweep is ``KEY=V1,V2,...`` with KEY a dotted scenario key
(``sensor.noise_var``, ``radio.baud``, ``guard.r_warn``, ...). Two keys are
shorthands for values inside the leader's maneuver list: ``leader.decel``
sets the deceleration of every brake/stop/stop_and_go maneuver and
``leader.brake_decel`` only of the brakes and stops. Every point is
validated when the campaign is planned, so a bad key or value is refused
before anything runs.
"""

from __future__ import annotations

import itertools
import json
from dataclasses import dataclass

from ..config import Scenario, ScenarioError
from ..errors import UsageError

__all__ = ["Point", "parse_sweeps", "build_points", "apply_point"]

MANEUVER_KEYS = {"leader.decel": ("brake", "stop", "stop_and_go"), "leader.brake_decel": ("brake", "stop")}


@dataclass(frozen=True)
class Point:
    """One parameter point: its id and the overrides that define it."""

    id: int
    overrides: tuple[tuple[str, object], ...]

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={v}" for k, v in self.overrides) or "(scenario as is)"

    def as_json(self) -> str:
        return json.dumps(dict(self.overrides), sort_keys=True)


def _parse_value(text: str):
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    return text


def parse_sweeps(specs: list[str]) -> list[tuple[str, list]]:
    """``["sensor.noise_var=0.5,1,2"]`` -> ``[("sensor.noise_var", [0.5, 1, 2])]``."""
    out = []
    for spec in specs or []:
        key, sep, values = spec.partition("=")
        if not sep or not key or not values:
            raise UsageError(f"--sweep {spec!r}: expected KEY=V1,V2,... (e.g. sensor.noise_var=0.5,1.0,2.0)")
        vals = [_parse_value(v.strip()) for v in values.split(",") if v.strip()]
        if not vals:
            raise UsageError(f"--sweep {spec!r}: no values")
        out.append((key.strip(), vals))
    return out


def parse_overrides(items: list[str], flag: str = "--set") -> dict:
    """``["guard.trigger=predictive", "formation.wingmen=8"]`` -> ``{"guard.trigger": "predictive", ...}``:
    one value per key, typed as a ``--sweep`` value is."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise UsageError(f"{flag} {item!r}: expected KEY=VALUE (e.g. guard.trigger=predictive)")
        out[key.strip()] = _parse_value(value.strip())
    return out


def apply_point(scn: Scenario, overrides) -> Scenario:
    """The scenario with one point's overrides, validated."""
    plain, data = {}, None
    for key, value in overrides:
        if key in MANEUVER_KEYS:
            data = data or scn.model_dump()
            kinds = MANEUVER_KEYS[key]
            for m in data["leader"]["maneuvers"]:
                if m["kind"] in kinds:
                    m["decel"] = value
        else:
            plain[key] = value
    if data is not None:
        try:
            scn = Scenario.model_validate(data)
        except Exception as exc:  # pydantic ValidationError
            raise ScenarioError(f"<sweep of {scn.name}>: {exc}") from None
    if plain:
        try:
            scn = scn.with_overrides(**plain)
        except KeyError as exc:
            raise UsageError(f"--sweep: {exc.args[0]!r} is not a section of the scenario") from None
    return scn


def build_points(scn: Scenario, sweeps: list[tuple[str, list]]) -> list[tuple[Point, Scenario]]:
    """Cartesian product of the sweeps, each point validated."""
    keys = [k for k, _ in sweeps]
    out = []
    for i, combo in enumerate(itertools.product(*[v for _, v in sweeps]) if sweeps else [()]):
        pt = Point(i, tuple(zip(keys, combo)))
        try:
            out.append((pt, apply_point(scn, pt.overrides)))
        except ScenarioError as exc:
            raise ScenarioError(f"--sweep point {pt.label}: {exc}") from None
    return out
