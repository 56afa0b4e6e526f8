"""CAV state (struct of arrays), the phases of the paper, and the task log."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

IDLE, TO_PICKUP, DWELL, TO_DROPOFF = 0, 1, 2, 3
PHASE_NAMES = ("idle", "to_pickup", "dwell", "to_dropoff")
NUM_PHASES = len(PHASE_NAMES)


#: the fields of :meth:`Fleet.loop_state`, in its order (the compiled loop unpacks them so)
LOOP_STATE = (
    "next_edge",
    "phase",
    "pickup",
    "dropoff",
    "dwell_until_s",
    "phase_since_s",
    "task_pickup_s",
    "pending",
)


@dataclass
class Fleet:
    phase: np.ndarray  # (C,) int8, one of IDLE / TO_PICKUP / DWELL / TO_DROPOFF
    phase_since_s: np.ndarray  # (C,) [s] when the current phase began
    pickup: np.ndarray  # (C,) int64 pickup node of the current task, -1 none
    dropoff: np.ndarray  # (C,) int64 drop-off node of the current task, -1 none
    next_edge: np.ndarray  # (C,) int64 edge to take at the end of the current edge, -1 none
    pending: np.ndarray  # (C,) bool: at an intersection with a route choice, waiting for it
    dwell_until_s: np.ndarray  # (C,) [s] end of boarding
    task_start_s: np.ndarray  # (C,) [s] the current task began (start toward pickup)
    task_pickup_s: np.ndarray  # (C,) [s] the current task's pickup time, nan before

    @classmethod
    def empty(cls, n: int) -> Fleet:
        return cls(
            phase=np.zeros(n, np.int8),
            phase_since_s=np.zeros(n),
            pickup=np.full(n, -1, np.int64),
            dropoff=np.full(n, -1, np.int64),
            next_edge=np.full(n, -1, np.int64),
            pending=np.zeros(n, bool),
            dwell_until_s=np.zeros(n),
            task_start_s=np.full(n, np.nan),
            task_pickup_s=np.full(n, np.nan),
        )

    def loop_state(self) -> tuple:
        """The fleet's arrays for the compiled code, in the order of :data:`LOOP_STATE`: built
        per call, so a restore that puts new arrays in place of the old is always seen."""
        return (
            self.next_edge,
            self.phase,
            self.pickup,
            self.dropoff,
            self.dwell_until_s,
            self.phase_since_s,
            self.task_pickup_s,
            self.pending,
        )

    def target(self) -> np.ndarray:
        """(C,) node each CAV is driving to: pickup when empty, drop-off when loaded, -1 else."""
        return np.where(
            self.phase == TO_PICKUP,
            self.pickup,
            np.where(self.phase == TO_DROPOFF, self.dropoff, -1),
        )

    def set_phase(self, cavs, phase: int, t: float) -> None:
        self.phase[cavs] = phase
        self.phase_since_s[cavs] = t


@dataclass
class TaskLog:
    """Completed tasks, appended at drop-off; read as arrays with :meth:`table`."""

    rows: list = field(default_factory=list)

    COLUMNS = ("cav", "pickup_node", "dropoff_node", "start_s", "pickup_s", "dropoff_s", "phase")

    def add(
        self,
        cav: int,
        pickup: int,
        dropoff: int,
        start: float,
        picked: float,
        dropped: float,
        phase: int,
    ) -> None:
        self.rows.append((cav, pickup, dropoff, start, picked, dropped, phase))

    def __len__(self) -> int:
        return len(self.rows)

    def table(self) -> dict[str, np.ndarray]:
        arr = np.array(self.rows, dtype=np.float64).reshape(-1, len(self.COLUMNS))
        out = {name: arr[:, i] for i, name in enumerate(self.COLUMNS)}
        for name in ("cav", "pickup_node", "dropoff_node", "phase"):
            out[name] = out[name].astype(np.int64)
        return out
