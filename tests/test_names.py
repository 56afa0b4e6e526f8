"""One name, one meaning: a public function or method name defined in several modules of the
simulator core means the same thing in each of them.

Every such name is pinned here with the meaning its definitions share; a new repeat, or a
repeat in another module, fails until it is added deliberately (or renamed). The kinds:

- *interface*: the same operation on different owners (``reset``, ``tick``, ``table``);
- *delegate*: the simulator's method forwards to the planner's, at the simulator's clock;
- *engine twin*: the compiled kernel computes what the numpy method does, bit for bit;
- *model*: the twin's per-edge array of the equation the module ``travel_time`` defines.
"""

from __future__ import annotations

import ast
import collections
from pathlib import Path

import carshare_env.core

CORE = Path(carshare_env.core.__file__).parent

#: name -> (the modules that define it, the meaning they share)
REPEATED: dict[str, tuple[set[str], str]] = {
    "add": ({"fleet", "requests"}, "interface: append one row to a log or book"),
    "apply_schedule": ({"micro", "traffic"}, "interface: the traffic backends' schedule at t"),
    "autopilot": ({"planner", "simulator"}, "delegate: the rule's next hop"),
    "cost_rows": ({"planner", "simulator"}, "delegate: cost-to-target rows"),
    "decision_costs": (
        {"routing_kernels", "planner", "simulator"},
        "delegate and engine twin: slot costs under beta = 0 and the configured beta",
    ),
    "empty": ({"fleet", "metrics", "traffic"}, "interface: a zeroed instance for n rows"),
    "loop_state": (
        {"fleet", "metrics", "traffic", "twin"},
        "interface: the owner's arrays for the compiled code, one plain tuple built per call",
    ),
    "relocate": ({"micro", "traffic"}, "interface: teleport one background vehicle"),
    "reset": (
        {"demand", "micro", "requests", "service", "simulator", "traffic", "twin"},
        "interface: the state at the start of an episode",
    ),
    "route_weights": ({"planner", "simulator"}, "delegate: eq. 2 weights per edge"),
    "sense": ({"twin_kernels", "twin"}, "engine twin: one tick of sensing into the twin"),
    "slot_costs": ({"planner", "simulator"}, "delegate: cost-to-target via each exit slot"),
    "speeds": ({"micro", "traffic"}, "interface: the traffic backends' per-edge speeds"),
    "t_dynamic": ({"travel_time", "twin"}, "model: Greenshields travel time"),
    "t_free": ({"travel_time", "twin"}, "model: free-flow travel time"),
    "table": (
        {"disruptions", "fleet", "requests", "service"},
        "interface: the episode's records, one row each",
    ),
    "tick": (
        {"micro", "service", "simulator", "traffic"},
        "interface: advance the owner by one tick",
    ),
}


def _public_names() -> dict[str, set[str]]:
    """Public module-level functions and methods of each core module: name -> modules."""
    found: dict[str, set[str]] = collections.defaultdict(set)
    for path in sorted(CORE.glob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in tree.body:
            bodies = node.body if isinstance(node, ast.ClassDef) else [node]
            for sub in bodies:
                if isinstance(sub, ast.FunctionDef) and not sub.name.startswith("_"):
                    found[sub.name].add(path.stem)
    return found


def test_a_repeated_name_is_a_pinned_meaning():
    got = {n: m for n, m in _public_names().items() if len(m) > 1}
    new = {n: sorted(m) for n, m in got.items() if n not in REPEATED or m != REPEATED[n][0]}
    assert not new, (
        "a name is defined in several core modules: rename it, or pin its shared meaning in"
        f" REPEATED: {new}"
    )
    gone = sorted(set(REPEATED) - set(got))
    assert not gone, f"no longer repeated, drop from REPEATED: {gone}"
