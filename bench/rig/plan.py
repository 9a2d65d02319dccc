"""The rig plan: every decision about a run's nodes, taken once, in one place.

Built from the scenario, the gateway set-up and the vehicle file, it says which nodes make
the rig, in which order they start, what each is told (loop delay, pressure delay, sensor
window...) and on which segments it sits. Both clocks build each node's host from it with
one function, ``bench.rig.hosts.build_host``: the lock-step in its own process, a real-time
run in each node process, from the plan file the supervisor writes
(``bench.rig.planfile``). Neither decides anything the plan has not.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from bench.codec import Catalogue
from bench.gateway.impairment import resolved_impairment
from bench.scenario import GatewaySetup, Scenario
from bench.vehicle import Vehicle, load_vehicle


@dataclass(frozen=True)
class PlantSettings:
    """The train: everything it needs is in the plan's scenario and vehicle."""


@dataclass(frozen=True)
class BrakeUnitSettings:
    wsp: str  # adaptive, classic or off
    #: delay of the WSP's loop to compensate: speeds in, pressures out, plus the sensor window
    loop_delay_s: float
    #: how much longer than its own start-up timeout (5 s) the unit waits, brakes released,
    #: for the first command before it brakes fail-safe: the rig's start-up
    extra_startup_s: float = 0.0


@dataclass(frozen=True)
class EstimatorSettings:
    method: str
    #: how much earlier the pressure that acted was received than the speed (None: auto)
    pressure_delay_s: float | None
    wheel_radius_m: float | None
    lag_s: float | None = None  # fixed-lag only (None: its default)


@dataclass(frozen=True)
class DriverSettings:
    """The scenario's brake steps, with the car mass of its load: all in the plan."""


@dataclass(frozen=True)
class GatewaySettings:
    setup: GatewaySetup
    seed: int


@dataclass(frozen=True)
class RecorderSettings:
    """Both segments to disk; the run directory is the renderer's."""


Settings = (
    PlantSettings
    | BrakeUnitSettings
    | EstimatorSettings
    | DriverSettings
    | GatewaySettings
    | RecorderSettings
)


@dataclass(frozen=True)
class NodePlan:
    """One node of the rig."""

    name: str
    settings: Settings
    #: DBC node whose ``<Node>Status`` heartbeat shows it is up (None: it sends none)
    heartbeat: str | None
    #: its state is checkpointed and a restart resumes from it
    resumable: bool = False
    #: it sends or receives the secured message (BrakeCommand)
    secured: bool = False
    #: started once every other node is up: its first step is the scenario's time zero
    starts_scenario: bool = False
    #: another machine or container may run it (``bench run --attach``, ``bench agent``)
    attachable: bool = False


@dataclass(frozen=True)
class RigPlan:
    scenario: Scenario
    scenario_ref: str
    gateway: GatewaySetup
    vehicle: Vehicle
    #: speed path + pressure path latency through the gateway
    loop_delay_s: float
    #: nodes in start order (the lock-step steps them in this order too)
    nodes: tuple[NodePlan, ...]
    secoc: bool = False

    def node(self, name: str) -> NodePlan:
        for plan in self.nodes:
            if plan.name == name:
                return plan
        raise KeyError(f"the rig has no node {name!r}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n.name for n in self.nodes)


#: the nodes another machine or container may run (the compose rig's services); ``bench
#: agent`` offers these, and the plan marks them ``attachable``
ATTACHABLE = ("gateway", "plant", "brake_unit", "estimator")


def loop_delay(catalogue: Catalogue, setup: GatewaySetup, label: str = "") -> float:
    """Speed path + pressure path latency of the rig (what the WSP and the estimator face);
    ``label`` names the scenario file in errors."""
    speed = resolved_impairment(catalogue, setup, "AxleSpeed1", label).latency_s
    pressure = resolved_impairment(catalogue, setup, "BrakeCylinderPressure1", label).latency_s
    return speed + pressure


def make_plan(
    scenario: Scenario,
    scenario_ref: str,
    gateway: GatewaySetup,
    catalogue: Catalogue,
    *,
    secoc: bool = False,
    vehicle: Vehicle | None = None,
    wsp: str | None = None,
    startup_s: float = 0.0,
) -> RigPlan:
    """The rig for ``scenario`` with the gateway ``setup`` (the scenario's, or flags over it)
    and the wheel-slide protection ``wsp`` (default: the scenario's). ``startup_s``: how long
    the rig may take to start before the driver's first command (a real-time run's start-up
    timeout): the brake unit waits that long more before its fail-safe braking."""
    vehicle = vehicle or load_vehicle(scenario.vehicle)
    delay = loop_delay(catalogue, gateway, scenario.label)
    # a speed sample is the mean over its sensor window: it stands for the wheel that much
    # earlier, so both the WSP and the estimator's pairing add it to the bus delay
    compensation = delay + vehicle.sensor.window_s
    est = scenario.estimator
    if est.pressure_delay == "bench":
        pressure_delay: float | None = compensation
    elif est.pressure_delay == "auto":
        pressure_delay = None
    else:
        pressure_delay = float(est.pressure_delay)
    nodes = (
        NodePlan("recorder", RecorderSettings(), None, resumable=False),
        NodePlan(
            "gateway",
            GatewaySettings(gateway, scenario.seed),
            "Gateway",
        ),
        NodePlan("plant", PlantSettings(), "Plant", resumable=True),
        NodePlan(
            "brake_unit",
            BrakeUnitSettings(wsp or scenario.wsp, compensation, startup_s),
            "BrakeUnit",
            resumable=True,
            secured=True,
        ),
        NodePlan(
            "estimator",
            EstimatorSettings(est.method, pressure_delay, est.wheel_radius_m, est.lag_s),
            "Estimator",
            secured=True,
        ),
        NodePlan(
            "driver",
            DriverSettings(),
            "Driver",
            resumable=True,
            secured=True,
            starts_scenario=True,
        ),
    )
    nodes = tuple(replace(n, attachable=n.name in ATTACHABLE) for n in nodes)
    return RigPlan(scenario, scenario_ref, gateway, vehicle, delay, nodes, secoc)
