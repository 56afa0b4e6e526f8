"""Typed, frozen configuration of a carshare-env scenario.

A scenario is a YAML mapping (shipped ones live in ``carshare_env/scenarios``) that is
deep-merged with user overrides and validated into :class:`CarShareConfig`. Every field has a
unit (in its description) and a range; unknown keys and out-of-range values raise
:class:`ConfigError` with the field's full dotted path.

    >>> cfg = load_config("paper_campus", {"routing": {"beta": 0.05}})
    >>> cfg.routing.beta
    0.05
"""

from __future__ import annotations

import copy
import difflib
import importlib.resources
import typing
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator


class ConfigError(ValueError):
    """A scenario or override is malformed. The message names the offending field."""


def _number(value: Any) -> Any:
    """A number for a numeric field: ints, floats and numpy scalars pass (ints also for float
    fields); booleans and strings are refused, so ``n_cavs: true`` or ``beta: "0.1"`` never
    run as 1 or 0.1 (YAML's ``yes`` / ``on`` are booleans too)."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError("expected a number, not a boolean")
    if isinstance(value, (str, bytes)):
        raise ValueError("expected a number, not a string")
    if isinstance(value, np.generic):
        return value.item()
    return value


# the numeric field types of every config model (pydantic alone would take True as 1 and "3" as 3)
Int = Annotated[int, BeforeValidator(_number)]
Float = Annotated[float, BeforeValidator(_number)]
NodeId = Int | str
EdgeRef = tuple[NodeId, NodeId]


def check_seed(seed: Any, what: str = "seed") -> int | None:
    """An episode seed as a Python int (``None`` passes): ints and numpy integers >= 0;
    booleans, floats and strings are refused with a ``ValueError`` naming ``what``."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise ValueError(
            f"{what} must be a non-negative int (or None), got {type(seed).__name__} {seed!r}"
        )
    if seed < 0:
        raise ValueError(f"{what} must be a non-negative int (or None), got {seed!r}")
    return int(seed)


class _Strict(BaseModel):
    model_config = ConfigDict(
        extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False
    )


# --------------------------------------------------------------------------- network


class GridConfig(_Strict):
    rows: Int = Field(5, ge=2, le=1000, description="[-] rows of intersections")
    cols: Int = Field(5, ge=2, le=1000, description="[-] columns of intersections")
    block_m: Float = Field(100.0, gt=0.0, le=10_000.0, description="[m] block (edge) length")
    lanes: Int = Field(1, ge=1, le=8, description="[-] lanes per direction")
    speed_mps: Float = Field(13.9, gt=0.0, le=70.0, description="[m/s] free speed")
    two_way: bool = Field(
        True, description="two-way streets; false gives alternating one-way streets"
    )


class PlanarConfig(_Strict):
    n_nodes: Int = Field(60, ge=4, le=200_000, description="[-] intersections")
    area_m: Float = Field(1500.0, gt=0.0, le=1e6, description="[m] side of the square city")
    max_degree: Int = Field(
        4,
        ge=4,
        le=8,
        description="[-] max streets per intersection (4+: thinning keeps the map connected)",
    )
    lanes: Int = Field(1, ge=1, le=8, description="[-] lanes per direction")
    speed_mps: Float = Field(13.9, gt=0.0, le=70.0, description="[m/s] free speed")
    map_seed: Int = Field(0, ge=0, description="[-] seed of the map itself (not of the episode)")


class NetworkConfig(_Strict):
    source: Literal["campus", "grid", "planar", "graphml"] = Field(
        "campus", description="which road network to build"
    )
    grid: GridConfig = GridConfig()
    planar: PlanarConfig = PlanarConfig()
    graphml_path: str | None = Field(
        None, description="GraphML file in OSMnx conventions (source: graphml)"
    )
    k_max_vpm: Float = Field(
        0.15,
        gt=0.0,
        le=1.0,
        description="[veh/m per lane] jam density k_max (0.15 = 6.7 m per car)",
    )
    default_lanes: Int = Field(1, ge=1, le=8, description="[-] lanes where a loaded edge has none")
    default_speed_mps: Float = Field(
        13.9, gt=0.0, le=70.0, description="[m/s] free speed where a loaded edge has none"
    )
    disconnected: Literal["largest_scc", "error"] = Field(
        "largest_scc",
        description="a graph that is not strongly connected is reduced (with a warning) or"
        " rejected",
    )


# --------------------------------------------------------------------------- traffic


class TurnWeights(_Strict):
    straight: Float = Field(
        1.0, ge=0.0, le=1e6, description="[-] weight of going straight (|turn| < 45 deg)"
    )
    left: Float = Field(1.0, ge=0.0, le=1e6, description="[-] weight of a left turn")
    right: Float = Field(1.0, ge=0.0, le=1e6, description="[-] weight of a right turn")


class VolumeStep(_Strict):
    time_s: Float = Field(ge=0.0, le=1e7, description="[s] from this time on ...")
    n_vehicles: Int = Field(
        ge=0, le=10_000_000, description="[-] ... this many background vehicles"
    )


class IncidentConfig(_Strict):
    name: str = Field("incident", description="label in logs")
    edges: tuple[EdgeRef, ...] = Field(min_length=1, description="edges as [from_node, to_node]")
    start_s: Float = Field(ge=0.0, le=1e7, description="[s] incident begins")
    end_s: Float = Field(ge=0.0, le=1e7, description="[s] incident clears")
    speed_factor: Float = Field(1.0, gt=0.0, le=1.0, description="[-] multiplies free speed")
    capacity_factor: Float = Field(
        1.0, gt=0.0, le=1.0, description="[-] multiplies lanes (jam capacity)"
    )
    jam_fraction: Float = Field(
        0.0,
        ge=0.0,
        lt=1.0,
        description="[-] share of each edge's capacity held by stopped vehicles (a queue sensors"
        " see)",
    )

    @model_validator(mode="after")
    def _order(self) -> IncidentConfig:
        if self.end_s <= self.start_s:
            raise ValueError(f"end_s ({self.end_s}) must be after start_s ({self.start_s})")
        return self


class PhaseConfig(_Strict):
    name: str = Field(
        min_length=1, description="phase name, e.g. normal / congestion / post_congestion"
    )
    start_s: Float = Field(ge=0.0, le=1e7, description="[s] phase begins")


class MicroConfig(_Strict):
    step_s: Float = Field(
        0.2,
        gt=0.0,
        le=1.0,
        description="[s] micro backend: highway-env integration step (dt_s is split into round(dt_s"
        " / step_s) steps)",
    )
    lane_changes: bool = Field(
        True, description="micro backend: MOBIL lane changes on multi-lane edges"
    )


class TrafficConfig(_Strict):
    backend: Literal["meso", "micro"] = Field(
        "meso",
        description="mesoscopic queues (numpy), or microscopic IDM vehicles on highway-env (extra"
        " 'micro')",
    )
    micro: MicroConfig = MicroConfig()
    dt_s: Float = Field(1.0, gt=0.0, le=10.0, description="[s] simulation tick")
    v_min_mps: Float = Field(
        0.5, gt=0.0, le=10.0, description="[m/s] Greenshields speed floor v_min"
    )
    n_vehicles: Int = Field(40, ge=0, le=10_000_000, description="[-] background vehicles at t = 0")
    volume: tuple[VolumeStep, ...] = Field((), description="changes of background volume over time")
    incidents: tuple[IncidentConfig, ...] = Field(
        (), description="speed / capacity drops on named edges"
    )
    phases: tuple[PhaseConfig, ...] = Field(
        (PhaseConfig(name="normal", start_s=0.0),), min_length=1, description="named traffic phases"
    )
    turn_weights: TurnWeights = TurnWeights()
    max_wait_s: Float = Field(
        60.0, gt=0.0, le=1e5, description="[s] stuck this long at a full exit: teleport"
    )
    warmup_s: Float = Field(120.0, ge=0.0, le=1e5, description="[s] traffic runs before t = 0")

    @model_validator(mode="after")
    def _check(self) -> TrafficConfig:
        starts = [p.start_s for p in self.phases]
        if starts[0] != 0.0:
            raise ValueError("phases: the first phase must start at 0")
        if any(b <= a for a, b in zip(starts, starts[1:])):
            raise ValueError(f"phases: start_s must increase strictly, got {starts}")
        names = [p.name for p in self.phases]
        if len(set(names)) != len(names):
            raise ValueError(f"phases: names must be unique, got {names}")
        times = [v.time_s for v in self.volume]
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ValueError(f"volume: time_s must increase strictly, got {times}")
        return self


# --------------------------------------------------------------------------- sensing


class RSUConfig(_Strict):
    name: str = Field("rsu", description="label")
    node: NodeId | None = Field(None, description="place at this node (or give x_m, y_m)")
    x_m: Float | None = Field(None, allow_inf_nan=False, description="[m] position x")
    y_m: Float | None = Field(None, allow_inf_nan=False, description="[m] position y")
    range_m: Float | None = Field(
        None, gt=0.0, le=1e5, description="[m] covers every edge within this range"
    )
    edges: tuple[EdgeRef, ...] | None = Field(
        None, description="or: an explicit list of covered edges"
    )

    @model_validator(mode="after")
    def _check(self) -> RSUConfig:
        has_pos = self.node is not None or (self.x_m is not None and self.y_m is not None)
        if self.edges is None and not (has_pos and self.range_m is not None):
            raise ValueError(
                "an RSU needs either 'edges' or a position ('node' or 'x_m'+'y_m') and 'range_m'"
            )
        if self.node is not None and (self.x_m is not None or self.y_m is not None):
            raise ValueError("give an RSU either 'node' or 'x_m'/'y_m', not both")
        return self


class SensingConfig(_Strict):
    rsus: tuple[RSUConfig, ...] = Field((), description="roadside units")
    cav_radius_m: Float = Field(
        150.0, ge=0.0, le=1e5, description="[m] a CAV sees every edge within this radius"
    )
    miss_prob: Float = Field(
        0.0, ge=0.0, lt=1.0, description="[-] probability that a detector misses a vehicle"
    )
    delay_s: Float = Field(
        0.0, ge=0.0, le=1e4, description="[s] V2N latency before the twin gets data"
    )
    aoi_edges: Literal["all", "uncovered"] | tuple[EdgeRef, ...] = Field(
        "all", description="edges of the spatial mean AoI: all, those no RSU covers, or a list"
    )
    full_information: bool = Field(
        False,
        description="the twin observes every edge every tick (AoI 0; the perfect-information"
        " reference), RSU flags unchanged",
    )


# --------------------------------------------------------------------------- fleet and demand


class FleetConfig(_Strict):
    n_cavs: Int = Field(
        3, ge=1, le=100_000, description="[-] connected autonomous vehicles (agents)"
    )
    start_nodes: tuple[NodeId, ...] | None = Field(
        None, description="start node per CAV (default: drawn from the pickup nodes)"
    )
    dwell_s: Float = Field(10.0, ge=0.0, le=3600.0, description="[s] boarding time at a pickup")


class TripConfig(_Strict):
    cav: Int = Field(ge=0, description="index of the CAV")
    pickup: NodeId
    dropoff: NodeId
    start_s: Float = Field(0.0, ge=0.0, le=1e7, description="[s] the CAV starts toward the pickup")
    start_loaded: bool = Field(False, description="the CAV starts at the pickup, already loaded")


class ZoneConfig(_Strict):
    name: str = Field("zone", description="label")
    nodes: tuple[NodeId, ...] = Field(min_length=1, description="origin nodes of the zone")
    rate_per_min: Float = Field(
        ge=0.0, le=1e6, description="[1/min] requests from the zone, split evenly over its nodes"
    )


class DemandConfig(_Strict):
    mode: Literal["repeated", "scripted", "on_demand"] = Field(
        "repeated",
        description="repeated: a new task when one ends (the paper); scripted: a trip list;"
        " on_demand: Poisson requests",
    )
    pickup_nodes: tuple[NodeId, ...] | None = Field(
        None, description="pickup node set (default: all nodes)"
    )
    pickup_weights: tuple[Float, ...] | None = Field(
        None, description="[-] weights of pickup_nodes"
    )
    dropoff_nodes: tuple[NodeId, ...] | None = Field(
        None, description="drop-off node set (default: all nodes)"
    )
    dropoff_weights: tuple[Float, ...] | None = Field(
        None, description="[-] weights of dropoff_nodes"
    )
    trips: tuple[TripConfig, ...] = Field((), description="scripted trips")
    rate_per_min: Float = Field(
        1.0,
        ge=0.0,
        le=1e6,
        description="[1/min] on_demand: requests from pickup_nodes, split by pickup_weights",
    )
    zones: tuple[ZoneConfig, ...] = Field(
        (), description="on_demand: per-zone rates (replace rate_per_min)"
    )
    rate_profile: dict[str, Float] = Field(
        {}, description="[-] on_demand: rate multiplier per traffic phase name (default 1)"
    )
    max_wait_s: Float = Field(
        300.0, gt=0.0, le=1e6, description="[s] a request not picked up this long is dropped"
    )
    dispatcher: Literal["greedy_nearest", "optimal"] = Field(
        "greedy_nearest",
        description="on_demand: oldest request to nearest CAV, or min total pickup time",
    )
    dispatch_interval_s: Float = Field(
        10.0, gt=0.0, le=1e5, description="[s] on_demand: time between dispatch batches"
    )
    allow_reassign: bool = Field(
        False, description="on_demand: a CAV on its way to a pickup may be re-assigned"
    )
    idle_policy: Literal["stay", "aoi_patrol"] = Field(
        "stay",
        description="idle CAVs: wait at the node, or drive to the stalest edge (AoI-weighted cost)",
    )
    idle_decision_interval_s: Float = Field(
        30.0, gt=0.0, le=1e5, description="[s] a waiting idle CAV decides again after this long"
    )

    @model_validator(mode="after")
    def _check(self) -> DemandConfig:
        for name, mult in self.rate_profile.items():
            if not (0.0 <= mult <= 1e6) or mult != mult:
                raise ValueError(f"rate_profile['{name}'] must be in [0, 1e6], got {mult}")
        for kind in ("pickup", "dropoff"):
            nodes, weights = getattr(self, f"{kind}_nodes"), getattr(self, f"{kind}_weights")
            if weights is None:
                continue
            if nodes is None or len(nodes) != len(weights):
                raise ValueError(f"{kind}_weights needs one weight per entry of {kind}_nodes")
            if not all(0 <= w < float("inf") for w in weights) or sum(weights) <= 0:
                raise ValueError(
                    f"{kind}_weights must be finite, >= 0 with a positive sum, got {list(weights)}"
                )
        if self.mode == "scripted" and not self.trips:
            raise ValueError("mode 'scripted' needs at least one entry in 'trips'")
        return self


class InformedRoutingConfig(_Strict):
    """Parameters of the partial-information reference ``informed_aoi_shortest_path``
    (``baselines/informed_aoi_shortest_path.py``): how much it trusts the generator's public
    config (``disruptions.incidents``) when it weighs what the twin has not seen."""

    prior_scale: Float = Field(
        1.0,
        ge=0.0,
        le=100.0,
        description="[-] multiplies the prior hazard of an unseen incident on a stale edge (0: no"
        " prior)",
    )
    memory_scale: Float = Field(
        1.0,
        gt=0.0,
        le=100.0,
        description="[-] multiplies the config's duration range in a seen jam's survival",
    )
    structure_scale: Float = Field(
        1.0,
        ge=0.0,
        le=100.0,
        description="[-] multiplies the probability that a seen jam's reverse and adjacent"
        " stretch edges are jammed too (0: no structure)",
    )
    delay_scale: Float = Field(
        1.0,
        ge=0.0,
        le=100.0,
        description="[-] multiplies the expected delay of a jam the twin has not seen (risk"
        " aversion)",
    )
    jam_threshold: Float = Field(
        0.5,
        gt=0.0,
        lt=1.0,
        description="[-] k_hat / k_max at or above which an estimate counts as a seen jam",
    )
    loaded: Literal["informed", "rule"] = Field(
        "informed",
        description="loaded CAVs: on the informed weights, or on the twin's latest data (beta ="
        " 0, the rule's loaded phase)",
    )


class RoutingConfig(_Strict):
    beta: Float = Field(
        0.02,
        ge=0.0,
        le=10.0,
        description="[1/s] AoI decay of eq. 2 for empty CAVs (0 = ignore AoI)",
    )
    informed: InformedRoutingConfig = Field(
        InformedRoutingConfig(),
        description="the partial-information reference informed_aoi_shortest_path",
    )


class RewardConfig(_Strict):
    delivery: Float = Field(1.0, ge=-1e6, le=1e6, description="[1/task] per drop-off of this CAV")
    pickup: Float = Field(0.2, ge=-1e6, le=1e6, description="[1/pickup] per pickup of this CAV")
    time_cost: Float = Field(0.001, ge=0.0, le=1e6, description="[1/s] cost per simulated second")
    info_gain: Float = Field(
        0.0005,
        ge=-1e6,
        le=1e6,
        description="[1/s] per second of AoI this CAV's sensing reset (shared)",
    )
    team_aoi: Float = Field(
        0.0,
        ge=0.0,
        le=1e6,
        description="[1/s^2] team penalty: spatial mean AoI integrated over the step",
    )
    team_delivery: Float = Field(
        0.0,
        ge=-1e6,
        le=1e6,
        description="[1/task] per drop-off of any CAV of the fleet (shared by every CAV)",
    )


class EnvConfig(_Strict):
    max_slots: Int = Field(
        6,
        ge=1,
        le=64,
        description="[-] exit slots per decision (action = 1 + max_slots); max out-degree of a map",
    )
    max_step_s: Float = Field(
        60.0, gt=0.0, le=1e5, description="[s] longest simulated time of one env step"
    )
    invalid_action: Literal["noop", "raise"] = Field(
        "noop",
        description="a masked or out-of-range action: treated as no-op and counted, or ValueError",
    )
    transport_control: Literal["autopilot", "policy"] = Field(
        "autopilot",
        description="loaded CAVs: fastest route (β = 0, the paper) or the policy decides",
    )
    stale_threshold_s: Float = Field(
        60.0, gt=0.0, le=1e6, description="[s] AoI above which an edge counts as stale"
    )
    time_scale_s: Float = Field(
        60.0,
        gt=0.0,
        le=1e6,
        description="[s] scale s of time features, observed as x / (x + s) in [0, 1)",
    )
    render_color: Literal["aoi", "density", "speed"] = Field(
        "aoi",
        description="rendered frames colour edges by the twin's AoI, density estimate k_hat, or"
        " speed estimate / free speed",
    )
    infos: Literal["full", "flat", "lean"] = Field(
        "flat",
        description="per-agent infos: full (nested reward_components, phase names; v0), flat"
        " (numbers and fixed-shape arrays only: reward_<name>, phase indices) or lean (only what a"
        " trainer needs)",
    )
    action_mask: Literal["both", "obs", "info"] = Field(
        "obs",
        description="where the action mask goes: obs[agent]['action_mask'],"
        " infos[agent]['action_mask'] with a bare observation (no action_mask key), or both (v0)",
    )
    rewards: RewardConfig = RewardConfig()


class ObservationConfig(_Strict):
    mode: Literal["vector", "graph"] = Field(
        "vector",
        description="per-CAV observation: the flat slot vector, or the whole road graph (node and"
        " edge features, edge_index)",
    )
    features: Literal["base", "route_aoi", "route_risk"] = Field(
        "base",
        description="vector features: base (58 for 6 slots), or route_aoi: + per slot the AoI and"
        " the twin's jams along its fastest route to the target, + the shares of jammed and"
        " stale-jammed edges (78 for 6 slots), or route_risk (the v1 tasks): + per slot, along"
        " its route and on the route's reverse and adjacent edges, the incident generator's"
        " prior risk, AoI, last-seen density and time since a seen jam was first seen, + the"
        " shares of open jams and the mean prior risk (108 for 6 slots)",
    )
    diagnostic_truth: bool = Field(
        False,
        description="DIAGNOSTIC ONLY, never for a shipped policy or a benchmark task: + per slot"
        " the TRUE max density / k_max along the slot's route, from the simulator's true traffic"
        " (carshare_env/envs/diagnostic_truth.py; the privileged check of docs/learned.md);"
        " needs observation.mode: vector",
    )

    @model_validator(mode="after")
    def _check(self) -> ObservationConfig:
        if self.features != "base" and self.mode != "vector":
            raise ValueError(
                f"observation.features: {self.features} extends the vector observation;"
                " observation.mode: graph takes features: base"
            )
        if self.diagnostic_truth and self.mode != "vector":
            raise ValueError(
                "observation.diagnostic_truth: true extends the vector observation;"
                " observation.mode: graph takes diagnostic_truth: false"
            )
        return self


class SimulatorConfig(_Strict):
    kernels: Literal["auto", "numpy", "numba"] = Field(
        "auto",
        description="engine of the tick loops, chosen once per simulator (same results either"
        " way): auto = numba when it is installed and CARSHARE_ENV_NUMBA is not 0, else numpy;"
        " numba = an error when it cannot run",
    )


class EvaluationConfig(_Strict):
    policy_map: dict[str, str] = Field(
        {},
        description="agent -> policy for CAVs that follow a fixed policy (e.g. cav_0:"
        " free_flow_shortest_path)",
    )
    travel_time_cavs: tuple[Int, ...] | None = Field(
        None, description="CAVs whose trips make mean_travel_time_s (default: every CAV)"
    )
    paper_reference: bool = Field(
        False,
        description="summary.md adds the paper's Tables III/IV rows (the scenario reproduces its"
        " experiment)",
    )


class SeedRange(_Strict):
    start: Int = Field(ge=0, le=2**63 - 1, description="[-] first seed of the range")
    stop: Int = Field(ge=1, le=2**63, description="[-] one past the last seed of the range")

    @model_validator(mode="after")
    def _check(self) -> SeedRange:
        if self.stop <= self.start:
            raise ValueError(f"seed range stop ({self.stop}) must be above start ({self.start})")
        return self

    def seeds(self, n: int | None = None) -> range:
        """The first ``n`` seeds of the range (all of it by default); more than it holds is an
        error."""
        size = self.stop - self.start
        if n is None:
            n = size
        if not 0 <= n <= size:
            raise ValueError(
                f"asked for {n} seeds of the range [{self.start}, {self.stop}), which holds {size}"
            )
        return range(self.start, self.start + n)


class TaskSeeds(_Strict):
    """A benchmark task's three disjoint seed ranges: training (and beta tuning) draws only from
    ``train``, checkpoint and approach selection uses ``validation``, reported numbers use
    ``test``."""

    train: SeedRange = SeedRange(start=1000, stop=2**31)
    validation: SeedRange = SeedRange(start=500, stop=600)
    test: SeedRange = SeedRange(start=0, stop=100)

    @model_validator(mode="after")
    def _check(self) -> TaskSeeds:
        ranges = [("train", self.train), ("validation", self.validation), ("test", self.test)]
        for i, (na, a) in enumerate(ranges):
            for nb, b in ranges[i + 1 :]:
                if a.start < b.stop and b.start < a.stop:
                    raise ValueError(
                        f"task.seeds.{na} [{a.start}, {a.stop}) overlaps task.seeds.{nb}"
                        f" [{b.start}, {b.stop})"
                    )
        return self


class TaskConfig(_Strict):
    """Benchmark-task metadata of a scenario (absent on plain scenarios). Changing a task's map,
    generator ranges, seed ranges or tuned beta bumps ``version``."""

    id: str = Field(min_length=1, description="registry id, e.g. carshare_env/Campus-Incidents-v0")
    version: Int = Field(0, ge=0, le=10_000, description="[-] task version (the id's -vN suffix)")
    seeds: TaskSeeds = TaskSeeds()
    tuned_beta: Float | None = Field(
        None,
        ge=0.0,
        le=10.0,
        description="[1/s] beta of aoi_shortest_path, tuned by the evaluator on train seeds",
    )
    test_episodes: Int = Field(
        100, ge=1, le=100_000, description="[-] test seeds the suite reports on"
    )
    held_out: bool = Field(
        False, description="a map no shipped policy was trained on (generalisation)"
    )
    description: str = Field("", description="one line: what the task tests")

    @model_validator(mode="after")
    def _check(self) -> TaskConfig:
        if not self.id.endswith(f"-v{self.version}"):
            raise ValueError(f"task.id {self.id!r} must end with -v{self.version} (task.version)")
        size = self.seeds.test.stop - self.seeds.test.start
        if self.test_episodes > size:
            raise ValueError(
                f"task.test_episodes ({self.test_episodes}) exceeds the test range's {size} seeds"
            )
        return self


# --------------------------------------------------------------------------- disruptions


def _check_range(
    owner: str, name: str, value: tuple | None, lo: float, hi: float, open_lo: bool = False
) -> None:
    """A ``[lo, hi]`` range field: two numbers, ``lo <= hi``, both inside the field's bounds."""
    if value is None:
        return
    a, b = value
    if not (a > lo if open_lo else a >= lo) or not b <= hi or a != a or b != b:
        bound = f"({lo:g}, {hi:g}]" if open_lo else f"[{lo:g}, {hi:g}]"
        raise ValueError(f"{owner}.{name} = [{a}, {b}] must lie in {bound}")
    if b < a:
        raise ValueError(f"{owner}.{name} = [{a}, {b}]: the low end is above the high end")


# when and where a drawn disruption happens: the fields every kind shares
def _phase_field() -> Any:
    return Field(
        "congestion",
        description="drawn inside this traffic phase's window (null: the whole episode)",
    )


def _start_field() -> Any:
    return Field(
        None,
        description="[s] [lo, hi] start after the window opens, >= 0 and below the window's length"
        " (null: uniform where the whole duration fits)",
    )


def _duration_field() -> Any:
    return Field(
        (120.0, 300.0),
        description="[s] [lo, hi] duration, > 0; the shortest fits the window (a longer one is cut"
        " at the window's end)",
    )


def _placement_field() -> Any:
    return Field(
        "demand",
        description="where: weighted by the edges' use on free-flow fastest pickup <-> drop-off"
        " paths, or uniform",
    )


def _check_window(owner: str, sub: Any) -> None:
    _check_range(owner, "start_s", sub.start_s, 0.0, 1e7)
    _check_range(owner, "duration_s", sub.duration_s, 0.0, 1e7, open_lo=True)


class _DrawnWindow(_Strict):
    """When a drawn disruption happens: inside a traffic phase's window, for a drawn duration."""

    phase: str | None = _phase_field()
    start_s: tuple[Float, Float] | None = _start_field()
    duration_s: tuple[Float, Float] = _duration_field()


class DrawnIncidents(_DrawnWindow):
    count: tuple[Int, Int] = Field(
        (0, 0), description="[-] [lo, hi] incidents per episode, within [0, 64] (0, 0: none)"
    )
    edges: tuple[Int, Int] = Field(
        (1, 3),
        description="[-] [lo, hi] edges of each incident's connected stretch, within [1, 32]",
    )
    both_directions: Float = Field(
        0.5,
        ge=0.0,
        le=1.0,
        description="[-] probability that the stretch's opposite direction is hit too",
    )
    uncovered_only: bool = Field(
        False,
        description="only on edges no RSU covers (where only a CAV that drives by sees the queue)",
    )
    jam_fraction: tuple[Float, Float] = Field(
        (0.6, 0.8),
        description="[-] [lo, hi] standing queue, share of capacity (what sensing sees),"
        " within [0, 0.99]",
    )
    speed_factor: tuple[Float, Float] = Field(
        (1.0, 1.0),
        description="[-] [lo, hi] multiplies free speed, within (0, 1] (invisible to the twin by"
        " itself)",
    )
    capacity_factor: tuple[Float, Float] = Field(
        (1.0, 1.0),
        description="[-] [lo, hi] multiplies lanes, within (0, 1] (the twin sees only the queues it"
        " causes)",
    )
    placement: Literal["demand", "uniform"] = _placement_field()

    @model_validator(mode="after")
    def _check(self) -> DrawnIncidents:
        where = "disruptions.incidents"
        _check_range(where, "count", self.count, 0, 64)
        _check_range(where, "edges", self.edges, 1, 32)
        _check_range(where, "jam_fraction", self.jam_fraction, 0.0, 0.99)
        _check_range(where, "speed_factor", self.speed_factor, 0.0, 1.0, open_lo=True)
        _check_range(where, "capacity_factor", self.capacity_factor, 0.0, 1.0, open_lo=True)
        _check_window(where, self)
        return self


class DrawnSurges(_DrawnWindow):
    count: tuple[Int, Int] = Field(
        (0, 0), description="[-] [lo, hi] volume surges per episode, within [0, 64] (0, 0: none)"
    )
    vehicles: tuple[Int, Int] = Field(
        (20, 40),
        description="[-] [lo, hi] extra background vehicles of a surge, within [1, 100000]",
    )
    radius_m: tuple[Float, Float] = Field(
        (150.0, 250.0),
        description="[m] [lo, hi] the surge's area: edges whose midpoint is this near its centre"
        " node, within (0, 1e5]",
    )
    respawn_s: Float = Field(
        60.0,
        gt=0.0,
        le=1e5,
        description="[s] surge vehicles are trips that start in the area and leave the map after"
        " this long (then start again), at least traffic.dt_s",
    )
    placement: Literal["demand", "uniform"] = _placement_field()

    @model_validator(mode="after")
    def _check(self) -> DrawnSurges:
        where = "disruptions.surges"
        _check_range(where, "count", self.count, 0, 64)
        _check_range(where, "vehicles", self.vehicles, 1, 100_000)
        _check_range(where, "radius_m", self.radius_m, 0.0, 1e5, open_lo=True)
        _check_window(where, self)
        return self


class DrawnOutages(_DrawnWindow):
    count: tuple[Int, Int] = Field(
        (0, 0),
        description="[-] [lo, hi] RSU outages per episode, each on a different RSU, at most the"
        " RSUs (0, 0: none)",
    )

    @model_validator(mode="after")
    def _check(self) -> DrawnOutages:
        _check_range("disruptions.rsu_outages", "count", self.count, 0, 10_000)
        _check_window("disruptions.rsu_outages", self)
        return self


class DisruptionsConfig(_Strict):
    """Disruptions drawn afresh at every ``reset(seed)`` from their own generator (the last
    child of the episode's SeedSequence), the same for every policy on a seed."""

    incidents: DrawnIncidents = DrawnIncidents()
    surges: DrawnSurges = DrawnSurges()
    rsu_outages: DrawnOutages = DrawnOutages()

    @property
    def enabled(self) -> bool:
        return any(k.count[1] > 0 for k in (self.incidents, self.surges, self.rsu_outages))


class CarShareConfig(_Strict):
    name: str = Field("custom", description="scenario name")
    horizon_s: Float = Field(1500.0, gt=0.0, le=1e7, description="[s] simulated episode length")
    network: NetworkConfig = NetworkConfig()
    traffic: TrafficConfig = TrafficConfig()
    sensing: SensingConfig = SensingConfig()
    fleet: FleetConfig = FleetConfig()
    demand: DemandConfig = DemandConfig()
    routing: RoutingConfig = RoutingConfig()
    env: EnvConfig = EnvConfig()
    observation: ObservationConfig = ObservationConfig()
    simulator: SimulatorConfig = SimulatorConfig()
    evaluation: EvaluationConfig = EvaluationConfig()
    disruptions: DisruptionsConfig = DisruptionsConfig()
    task: TaskConfig | None = Field(
        None, description="benchmark-task metadata (seed ranges, tuned beta, version)"
    )

    @model_validator(mode="after")
    def _check(self) -> CarShareConfig:
        if self.fleet.start_nodes is not None and len(self.fleet.start_nodes) != self.fleet.n_cavs:
            raise ValueError(
                f"fleet.start_nodes has {len(self.fleet.start_nodes)} entries for"
                f" {self.fleet.n_cavs} CAVs"
            )
        ticks = self.horizon_s / self.traffic.dt_s
        if abs(ticks - round(ticks)) > 1e-6:
            raise ValueError(
                f"horizon_s ({self.horizon_s}) must be a whole number of ticks of traffic.dt_s"
                f" ({self.traffic.dt_s})"
            )
        unknown = set(self.demand.rate_profile) - {p.name for p in self.traffic.phases}
        if unknown:
            raise ValueError(
                f"demand.rate_profile names unknown phase(s) {sorted(unknown)};"
                f" phases are {[p.name for p in self.traffic.phases]}"
            )
        agents = {f"cav_{i}" for i in range(self.fleet.n_cavs)}
        bad = sorted(set(self.evaluation.policy_map) - agents)
        if bad:
            raise ValueError(
                f"evaluation.policy_map names unknown agent(s) {bad}; agents are"
                f" cav_0..cav_{self.fleet.n_cavs - 1}"
            )
        for i, cav in enumerate(self.evaluation.travel_time_cavs or ()):
            if not 0 <= cav < self.fleet.n_cavs:
                raise ValueError(
                    f"evaluation.travel_time_cavs[{i}] = {cav}, but there are {self.fleet.n_cavs}"
                    " CAVs"
                )
        for i, trip in enumerate(self.demand.trips):
            if trip.cav >= self.fleet.n_cavs:
                raise ValueError(
                    f"demand.trips[{i}].cav = {trip.cav}, but there are {self.fleet.n_cavs} CAVs"
                )
        if (
            self.task is not None
            and self.task.tuned_beta is not None
            and self.task.tuned_beta != self.routing.beta
        ):
            raise ValueError(
                f"task.tuned_beta ({self.task.tuned_beta}) must equal routing.beta"
                f" ({self.routing.beta}), so that aoi_shortest_path on a task is the tuned rule; to"
                " try another beta also set task.tuned_beta=null"
            )
        self._check_disruptions()
        return self

    def phase_windows(self) -> dict[str | None, tuple[float, float]]:
        """[start, end) [s] of every named traffic phase, cut at the horizon, and of the whole
        episode (key None): the windows drawn disruptions lie in."""
        phases = self.traffic.phases
        out: dict[str | None, tuple[float, float]] = {None: (0.0, float(self.horizon_s))}
        for i, p in enumerate(phases):
            end = phases[i + 1].start_s if i + 1 < len(phases) else self.horizon_s
            out[p.name] = (float(p.start_s), float(min(end, self.horizon_s)))
        return out

    def _check_disruptions(self) -> None:
        d = self.disruptions
        phases = [p.name for p in self.traffic.phases]
        windows = self.phase_windows()
        for kind in ("incidents", "surges", "rsu_outages"):
            sub = getattr(d, kind)
            if sub.count[1] > 0 and sub.phase is not None and sub.phase not in phases:
                raise ValueError(
                    f"disruptions.{kind}.phase '{sub.phase}' is not a traffic phase ({phases});"
                    " name one, or set it to null for the whole episode"
                )
            if sub.count[1] > 0:
                self._check_window_fits(f"disruptions.{kind}", sub, windows[sub.phase])
        n_rsus = len(self.sensing.rsus)
        if d.rsu_outages.count[1] > n_rsus:
            raise ValueError(
                f"disruptions.rsu_outages.count goes up to {d.rsu_outages.count[1]}, but there are"
                f" {n_rsus} RSUs"
            )
        if d.surges.count[1] > 0 and self.traffic.backend != "meso":
            raise ValueError("disruptions.surges needs traffic.backend 'meso'")
        if d.surges.count[1] > 0 and d.surges.respawn_s < self.traffic.dt_s:
            raise ValueError(
                f"disruptions.surges.respawn_s = {d.surges.respawn_s:g} s is shorter than a tick"
                f" (traffic.dt_s = {self.traffic.dt_s:g} s): a batch of surge vehicles lives at"
                " least one tick"
            )

    def _check_window_fits(self, where: str, sub: Any, window: tuple[float, float]) -> None:
        """Refuse a drawn kind whose window cannot hold it: a window past the horizon (or
        shorter than a tick), start offsets (``start_s``) past its end (the draw would squeeze
        them into its last tick), a shortest duration longer than the window when the start is
        uniform (every start would be the window's opening) in a phase that ends before the
        horizon (where the window ends at the horizon, a shortened run, this warns), or an
        earliest start plus shortest duration past the end of a phase that ends before the
        horizon (every one would be cut there). Running past the horizon is not refused: the
        episode ends first."""
        ws, we = window
        length = we - ws
        dt = self.traffic.dt_s
        if sub.phase is None:
            span = f"the whole episode, [0, {we:g}) s (horizon_s = {self.horizon_s:g})"
        else:
            span = (
                f"the window of phase '{sub.phase}', [{ws:g}, {we:g}) s"
                f" ({length:g} s long; horizon_s = {self.horizon_s:g})"
            )
        if length < dt:
            why = (
                f"starts at {ws:g} s, at or after the episode's end (horizon_s ="
                f" {self.horizon_s:g})"
                if ws >= self.horizon_s
                else f"has the window [{ws:g}, {we:g}) s, shorter than a tick (traffic.dt_s ="
                f" {dt:g})"
            )
            raise ValueError(
                f"{where}.phase '{sub.phase}' {why}: none of {where}.count ="
                f" [{sub.count[0]}, {sub.count[1]}] can be drawn; lengthen horizon_s, name another"
                f" phase or set {where}.count to [0, 0]"
            )
        lo, hi = sub.duration_s
        if sub.start_s is None:
            if lo > length:
                msg = (
                    f"{where}.duration_s = [{lo:g}, {hi:g}] s: even the shortest is longer than"
                    f" {span}, so every one would start at its opening"
                )
                if we < self.horizon_s:  # a phase that ends before the horizon: refused
                    raise ValueError(f"{msg}; shorten duration_s, or give {where}.start_s")
                # the window ends at the horizon: a shortened run of a longer experiment
                warnings.warn(
                    f"{msg} and last to the episode's end (a shortened run?); lengthen"
                    " horizon_s to draw the starts as the full experiment does",
                    UserWarning,
                    stacklevel=2,
                )
            return
        a, b = sub.start_s
        if b >= length:
            raise ValueError(
                f"{where}.start_s = [{a:g}, {b:g}] s counts from the window's opening, so it must"
                f" stay below {length:g} s, the length of {span}"
            )
        if we < self.horizon_s and a + lo > length:
            raise ValueError(
                f"{where}.start_s = [{a:g}, {b:g}] s with duration_s = [{lo:g}, {hi:g}] s: even"
                f" the earliest start plus the shortest duration ({a + lo:g} s) runs past the end"
                f" of {span}, where every one would be cut"
            )


# --------------------------------------------------------------------------- loading


def _format_loc(loc: tuple, tags: tuple[str, ...] = ()) -> str:
    """A pydantic error location as a dotted path, without pydantic's union-member tags
    (``int``, ``str``, ``tuple[...]``, ``literal[...]``, ``function-...``, or model names in
    ``tags``)."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
            continue
        text = str(part)
        if (
            text in ("int", "str", "float", "bool", *tags)
            or "[" in text
            or text.startswith(("literal", "function", "tuple"))
        ):
            continue
        out += ("." if out else "") + text
    return out or "<root>"


def _model_at(model: type[BaseModel] | None, loc: tuple) -> type[BaseModel] | None:
    """The config model that holds the field at ``loc`` (list indices and union tags skipped)."""
    for part in loc:
        if model is None:
            return None
        field = model.model_fields.get(part) if isinstance(part, str) else None
        if field is None:
            continue  # an index into a tuple, or a union member's tag
        ann = field.annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else _item_model(ann)
    return model


def _suggestion(model: type[BaseModel] | None, loc: tuple, parent: str) -> str:
    """``; did you mean 'routing.beta'?`` for an unknown key close to a valid one, else ''."""
    holder = _model_at(model, loc[:-1])
    if holder is None:
        return ""
    close = difflib.get_close_matches(str(loc[-1]), list(holder.model_fields), n=1, cutoff=0.6)
    if not close:
        return ""
    return f"; did you mean '{close[0] if parent == '<root>' else f'{parent}.{close[0]}'}'?"


def wrap_validation_error(
    err: ValidationError,
    prefix: str = "",
    title: str = "carshare-env config",
    tags: tuple[str, ...] = (),
    model: type[BaseModel] | None = None,
) -> ConfigError:
    """One :class:`ConfigError` listing every problem of ``err`` with its field's full path
    (and, given the validated ``model``, the nearest valid name of an unknown key)."""
    lines = []
    for e in err.errors():
        loc, hint = tuple(e["loc"]), ""
        if not loc and e["type"] == "value_error":  # a check across fields of the whole config
            lines.append(str(e["msg"]).removeprefix("Value error, "))
            continue
        if e["type"] == "extra_forbidden" and loc:
            # the unknown key verbatim: it may look like a union tag ('int', 'a[b]') or be ''
            parent = _format_loc(loc[:-1], tags)
            path = str(loc[-1]) if parent == "<root>" else f"{parent}.{loc[-1]}"
            if prefix:
                parent = prefix if parent == "<root>" else f"{prefix}.{parent}"
            hint = _suggestion(model, loc, parent)
        else:
            path = _format_loc(loc, tags)
        if prefix:
            path = prefix if path == "<root>" else f"{prefix}.{path}"
        if e["type"] == "extra_forbidden":
            lines.append(f"unknown key '{path}'{hint}")
        else:
            shown = repr(e.get("input"))
            if len(shown) > 60:
                shown = shown[:57] + "..."
            lines.append(
                f"field '{path}': {str(e['msg']).removeprefix('Value error, ')} (got {shown})"
            )
    return ConfigError(f"invalid {title}:\n  " + "\n  ".join(dict.fromkeys(lines)))


_wrap = wrap_validation_error


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Merge ``override`` into ``base`` recursively; mappings merge, everything else replaces."""
    out = copy.deepcopy(dict(base))
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def dotted_items(d: Any, prefix: str = "") -> dict[str, Any]:
    """A nested mapping (a dumped config) as ``{dotted.path: leaf}``, for field-by-field
    comparisons."""
    if isinstance(d, Mapping):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(dotted_items(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


def scenario_names() -> list[str]:
    """Names of the scenarios shipped as package data."""
    root = importlib.resources.files("carshare_env") / "scenarios"
    return sorted(p.name[: -len(".yaml")] for p in root.iterdir() if p.name.endswith(".yaml"))


def read_scenario(scenario: str | Path) -> dict[str, Any]:
    """Read a scenario mapping: a shipped scenario name, or a path to a YAML file."""
    text: str
    path = Path(scenario)
    if isinstance(scenario, Path) or str(scenario).endswith((".yaml", ".yml")) or path.exists():
        if not path.is_file():
            raise ConfigError(f"scenario file '{scenario}' does not exist")
        text = path.read_text()
    else:
        resource = importlib.resources.files("carshare_env") / "scenarios" / f"{scenario}.yaml"
        if not resource.is_file():
            raise ConfigError(
                f"unknown scenario '{scenario}'; shipped scenarios: {', '.join(scenario_names())}"
                " (or give a path to a YAML file)"
            )
        text = resource.read_text()
    data = parse_yaml_mapping(text, f"scenario '{scenario}'")
    return _resolve_extends(data, scenario)


#: longest chain of ``extends:`` (a scenario deriving from one that derives from ...)
MAX_EXTENDS = 4


def _resolve_extends(data: dict[str, Any], scenario: str | Path, depth: int = 0) -> dict[str, Any]:
    """A scenario with ``extends: <shipped scenario name>`` is that scenario with this file's
    keys deep-merged over it (mappings merge, everything else replaces); its ``name`` is its
    own (the file's stem unless it sets one), never the parent's."""
    if "extends" not in data:
        return data
    parent = data.pop("extends")
    if not isinstance(parent, str) or not parent or parent.endswith((".yaml", ".yml")):
        raise ConfigError(
            f"scenario '{scenario}': field 'extends' must name a shipped scenario, got {parent!r}"[
                :200
            ]
        )
    if depth >= MAX_EXTENDS:
        raise ConfigError(
            f"scenario '{scenario}': 'extends' chains more than {MAX_EXTENDS} scenarios (a cycle?)"
        )
    resource = importlib.resources.files("carshare_env") / "scenarios" / f"{parent}.yaml"
    if not resource.is_file():
        raise ConfigError(
            f"scenario '{scenario}': field 'extends' names unknown scenario '{parent}'; shipped"
            f" scenarios: {', '.join(scenario_names())}"
        )
    base = _resolve_extends(
        parse_yaml_mapping(resource.read_text(), f"scenario '{parent}'"), parent, depth + 1
    )
    data.setdefault("name", Path(str(scenario)).stem)
    return deep_merge(base, data)


def parse_yaml_mapping(text: str, what: str) -> dict[str, Any]:
    """A YAML document that must be a mapping (empty: ``{}``); ``what`` names it in errors."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{what} is not valid YAML: {exc}") from None
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{what} must be a YAML mapping, got {type(data).__name__}")
    return dict(data)


def build_config(data: Any) -> CarShareConfig:
    """Validate a plain mapping into a :class:`CarShareConfig` (raises :class:`ConfigError`)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"a config must be a mapping, got {type(data).__name__}")
    bad = [k for k in data if not isinstance(k, str)]
    if bad:
        raise ConfigError(f"config keys must be strings, got {bad[0]!r}")
    try:
        return CarShareConfig.model_validate(dict(data))
    except ValidationError as err:
        raise _wrap(err, model=CarShareConfig) from None


def validated(cfg: CarShareConfig) -> CarShareConfig:
    """``cfg`` itself if it passes validation again, else its validated copy or a
    :class:`ConfigError`: a config changed after validation (``model_copy(update=...)``
    skips every check) is never trusted as it is."""
    if not isinstance(cfg, CarShareConfig):
        raise ConfigError(f"expected a CarShareConfig, got {type(cfg).__name__}")
    fresh = build_config(cfg.model_dump(mode="python", round_trip=True, warnings=False))
    return cfg if fresh == cfg else fresh


def _check_override_keys(override: Any, path: str = "") -> None:
    if not isinstance(override, Mapping):
        where = f"at '{path}'" if path else "at the top level"
        raise ConfigError(
            f"overrides must be nested mappings {where}, got {type(override).__name__}"
        )
    for key in override:
        if not isinstance(key, str):
            raise ConfigError(f"override keys must be strings, got {key!r} at '{path or '<root>'}'")


def load_config(
    scenario: str | Path | Mapping[str, Any] | CarShareConfig | None = "paper_campus",
    overrides: Mapping[str, Any] | None = None,
) -> CarShareConfig:
    """Load a scenario (name, YAML path, mapping or config) and deep-merge ``overrides``."""
    if not isinstance(scenario, (str, Path, Mapping, CarShareConfig, type(None))):
        raise ConfigError(
            "a scenario must be a shipped name, a YAML path, a mapping or a CarShareConfig,"
            f" got {type(scenario).__name__} {scenario!r}"[:200]
        )
    if isinstance(scenario, CarShareConfig):
        base = scenario.model_dump(mode="python")
    elif isinstance(scenario, Mapping):
        base = dict(scenario)
    elif scenario is None:
        base = {}
    else:
        base = read_scenario(scenario)
        base.setdefault("name", Path(str(scenario)).stem)
    if overrides:
        _check_override_keys(overrides)
        base = deep_merge(base, overrides)
    return build_config(base)


def parse_set(assignments: list[str] | tuple[str, ...]) -> dict[str, Any]:
    """Turn ``["routing.beta=0.05", "fleet.n_cavs=5"]`` into a nested override mapping.

    Values are parsed as YAML scalars/flow collections (``0.05``, ``true``, ``[a, b]``),
    never evaluated as code.
    """
    out: dict[str, Any] = {}
    for item in assignments:
        if "=" not in item:
            raise ConfigError(f"--set expects dotted.key=value, got '{item}'")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        if not all(parts):
            raise ConfigError(f"--set has an empty key part in '{item}'")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError:
            raise ConfigError(f"--set value of '{key}' is not a YAML value: {raw!r}") from None
        node = out
        for part in parts[:-1]:
            nxt = node.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set '{key}' conflicts with an earlier --set of '{part}'")
            node = nxt
        node[parts[-1]] = value
    return out


#: config sections that choose how a run computes, never what it computes (same results)
ENGINE_SECTIONS = ("simulator",)


def results_dump(cfg: BaseModel) -> dict[str, Any]:
    """The config's JSON dump without :data:`ENGINE_SECTIONS`: what fingerprints of a model
    (snapshots, benchmark results) hash, so that a run on the numpy engine and one on numba
    carry the same fingerprint."""
    dump = cfg.model_dump(mode="json")
    for name in ENGINE_SECTIONS:
        dump.pop(name, None)
    return dump


def config_fields(
    model: type[BaseModel] = CarShareConfig, prefix: str = ""
) -> list[tuple[str, str, str, str]]:
    """Rows (dotted path, default, range, description) of every config field, for docs."""
    rows: list[tuple[str, str, str, str]] = []
    for name, field in model.model_fields.items():
        path = f"{prefix}{name}"
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            rows.extend(config_fields(ann, path + "."))
            continue
        item = _item_model(ann)
        bounds = []
        for meta in field.metadata:
            for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
                val = getattr(meta, attr, None)
                if val is not None:
                    bounds.append(
                        f"{sym} {val:g}" if isinstance(val, (int, float)) else f"{sym} {val}"
                    )
        default = "required" if field.is_required() else repr(field.default)
        if (
            isinstance(field.default, tuple)
            and field.default
            and isinstance(field.default[0], BaseModel)
        ):
            default = "[" + ", ".join(str(v.model_dump()) for v in field.default) + "]"
        rows.append((path, default, ", ".join(bounds), field.description or ""))
        if item is not None:
            direct = typing.get_origin(ann) is not tuple and item in typing.get_args(
                ann
            )  # `Model | None`
            rows.extend(config_fields(item, path + ("." if direct else "[].")))
    return rows


def _item_model(annotation: Any) -> type[BaseModel] | None:
    """The model inside ``tuple[Model, ...]`` (optionally ``| None``), else None."""
    for arg in typing.get_args(annotation) or ():
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg
        found = _item_model(arg)
        if found is not None:
            return found
    return None


def config_table_markdown() -> str:
    """Every field as a Markdown table (docs/configuration.md holds it; tests/test_docs.py
    checks that it is current). Brackets in descriptions are escaped: ``[s] [lo, hi]`` would
    otherwise be a reference link to the docs site's cross-referencer."""
    lines = ["| field | default | range | meaning [unit] |", "|---|---|---|---|"]
    for path, default, bounds, desc in config_fields():
        desc = desc.replace("[", "\\[").replace("]", "\\]")
        lines.append(f"| `{path}` | `{default}` | {bounds} | {desc} |")
    return "\n".join(lines)
