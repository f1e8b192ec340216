"""The paper's Mars rover: grid worlds, their slip dynamics, and the rover-only analyses.

Owns the grid geometry and slip models (:mod:`~ssprisk.rover.gridworld`), :class:`RoverGrid`
and the paper's maps (:mod:`~ssprisk.rover.grid`), and the analyses that need a map: the exact
failure probability, the collision floor and the worst-case chain. May import
:mod:`ssprisk.api`, :mod:`ssprisk.montecarlo` and everything below them.
"""

from ssprisk.rover.analyses import (
    CollisionFloor,
    WorstCaseChain,
    collision_floor,
    exact_failure_probability,
    static_failure_probability,
    worst_case_chain,
)
from ssprisk.rover.grid import PAPER_SEEDS, PAPER_SIZES, RoverGrid, paper_grid, paper_grid_spec

__all__ = [
    "RoverGrid",
    "paper_grid",
    "paper_grid_spec",
    "PAPER_SIZES",
    "PAPER_SEEDS",
    "exact_failure_probability",
    "static_failure_probability",
    "collision_floor",
    "CollisionFloor",
    "worst_case_chain",
    "WorstCaseChain",
]
