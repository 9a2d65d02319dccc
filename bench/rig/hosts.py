"""The one builder of a node's host from the rig plan, for both clocks.

The lock-step runs these hosts in one process, and every node process of a real-time run
builds its own with the same function (``bench.rig.node_process``, from the run's plan
file). ``check_plan`` builds them once before a real-time run, so
whatever a node would refuse (an unknown adhesion condition, radii for the wrong number of
axles, a noise rule on a signal that does not exist) is one error before anything starts.
This and ``bench.analysis`` are the only places where ``bench`` reaches into the node
packages.
"""

from __future__ import annotations

from bench.codec import Catalogue
from bench.driver.node import DriverNode
from bench.errors import ConfigError
from bench.gateway.host import GatewayHost
from bench.gateway.impairment import check_gateway
from bench.rig.plan import (
    BrakeUnitSettings,
    DriverSettings,
    EstimatorSettings,
    GatewaySettings,
    NodePlan,
    PlantSettings,
    RecorderSettings,
    RigPlan,
)
from bench.runtime.host import NodeHost
from brake_unit_emulator.bcu import BcuConfig
from brake_unit_emulator.node import WSP_KINDS, BrakeUnitNode
from estimator_node.node import EstimatorNode, make_bank
from plant.node import PlantNode

Host = NodeHost | GatewayHost
__all__ = ["WSP_KINDS", "build_host", "check_plan"]  # WSP_KINDS: the CLI's --wsp choices


def build_host(
    node: NodePlan, plan: RigPlan, catalogue: Catalogue, secoc_key: bytes | None = None
) -> Host:
    """The host of one node of the plan (the lock-step's and each node process's)."""
    s = node.settings
    key = secoc_key if node.secured else None
    if isinstance(s, GatewaySettings):
        return GatewayHost(catalogue, s.setup, s.seed)
    if isinstance(s, PlantSettings):
        return NodeHost(PlantNode.from_scenario(plan.scenario, plan.vehicle), catalogue)
    if isinstance(s, BrakeUnitSettings):
        unit = BrakeUnitNode.from_vehicle(
            plan.vehicle,
            wsp=s.wsp,
            loop_delay_s=s.loop_delay_s,
            startup_timeout_s=BcuConfig.startup_timeout_s + s.extra_startup_s,
            sample_s=catalogue.period("AxleSpeed"),
        )
        return NodeHost(unit, catalogue, secoc_key=key)
    if isinstance(s, EstimatorSettings):
        lag = {} if s.lag_s is None else {"lag_s": s.lag_s}
        bank = make_bank(
            plan.vehicle,
            s.method,
            s.pressure_delay_s,
            s.wheel_radius_m,
            sample_s=catalogue.period("AxleSpeed"),
            **lag,
        )
        return NodeHost(EstimatorNode(bank, s.method), catalogue, secoc_key=key)
    if isinstance(s, DriverSettings):
        driver = DriverNode(plan.scenario, plan.vehicle.mass(plan.scenario.train.load))
        return NodeHost(driver, catalogue, secoc_key=key)
    raise TypeError(f"no simulated host for {node.name} ({type(s).__name__})")


def check_plan(plan: RigPlan, catalogue: Catalogue, noise_flag: bool = False) -> None:
    """What the nodes will find wrong with ``plan``, found before any of them starts: a
    ConfigError naming the file and field (``noise_flag``: the noise came from --noise)."""
    check_gateway(catalogue, plan.gateway, plan.scenario.label, noise_flag)
    window, period = plan.vehicle.sensor.window_s, catalogue.period("AxleSpeed")
    if abs(window - period) > 1e-9:
        # the plant closes a sensor window per frame: another period would send each
        # window's speed more or less than once
        raise ConfigError(
            f"is {window * 1e3:g} ms, but the DBC sends AxleSpeed every {period * 1e3:g} ms",
            f"vehicle {plan.vehicle.name}",
            "sensor.window_s",
        )
    unit = plan.node("brake_unit").settings
    if unit.wsp not in WSP_KINDS:
        problem = f"must be one of {', '.join(WSP_KINDS)}; got {unit.wsp!r}"
        raise ConfigError(problem, plan.scenario.label, "brake_unit.wsp")
    for node in plan.nodes:
        if not isinstance(node.settings, RecorderSettings):
            build_host(node, plan, catalogue)
