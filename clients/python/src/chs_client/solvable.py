"""Which POGEMA instances no planner can solve: a proof by exhaustive search, where one is
small enough to make.

It exists because POGEMA's generator puts each goal in its agent's connected area but does
not check that the agents can get past each other. At 20x20 / 30 % obstacles it sometimes
puts two agents in a dead-end pocket of a few cells with their goals in the wrong order
(seeds 9016 and 9056 with 64 agents: a pocket of four cells in a line, the agent at its end
bound for its mouth, the other in between bound for the end). Nothing can solve such an
instance, so an SR below 1.00 there says nothing about the planner; the bench reports how
many instances were proven unsolvable and the SR of the rest beside the plain SR.

The proof: every connected area of free cells whose cells form a tree (no cycle, so no
rotation of agents around one is possible and every joint step of moves without swaps is
a sequence of single moves) and that is small enough is searched breadth first over the
configurations of its agents, one agent moving one cell at a time, arrived agents leaving
(`finish`) or staying (`nothing`). That is at least as permissive as every executor POGEMA
has (following, trains, any order), so an area whose search never reaches every agent
arriving cannot be solved by any of them. Larger or cyclic areas are never claimed
unsolvable.
"""

from __future__ import annotations

from collections import deque
from typing import Dict, List, Optional, Sequence, Set, Tuple

Cell = Tuple[int, int]

# The largest area searched (cells) and the most agents in it: at most
# 24 * 23 * 22 * 21 configurations of four agents.
MAX_CELLS = 24
MAX_AGENTS = 4


def unsolvable_agents(obstacles: Sequence[Sequence[int]], starts: Sequence[Cell],
                      targets: Sequence[Cell], on_target: str) -> List[int]:
    """The agents in areas proven unsolvable (empty when none could be proven)."""
    free = {(r, c) for r, row in enumerate(obstacles) for c, v in enumerate(row) if not v}
    area_of: Dict[Cell, int] = {}
    areas: List[List[Cell]] = []
    for cell in sorted(free):
        if cell not in area_of:
            areas.append(_flood(cell, free, area_of, len(areas)))
    members: Dict[int, List[int]] = {}
    for i, s in enumerate(starts):
        members.setdefault(area_of[tuple(s)], []).append(i)
    out: List[int] = []
    for a, agents in members.items():
        cells = areas[a]
        if len(cells) > MAX_CELLS or len(agents) > MAX_AGENTS or not _is_tree(cells):
            continue
        s = tuple(tuple(starts[i]) for i in agents)
        g = tuple(tuple(targets[i]) for i in agents)
        if not _solvable(set(cells), s, g, vanish=(on_target == "finish")):
            out.extend(agents)
    return sorted(out)


def _neighbours(cell: Cell) -> List[Cell]:
    r, c = cell
    return [(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)]


def _flood(start: Cell, free: Set[Cell], area_of: Dict[Cell, int], a: int) -> List[Cell]:
    area_of[start] = a
    todo, cells = [start], [start]
    while todo:
        for n in _neighbours(todo.pop()):
            if n in free and n not in area_of:
                area_of[n] = a
                todo.append(n)
                cells.append(n)
    return cells


def _is_tree(cells: List[Cell]) -> bool:
    """A connected area is a tree when it has one edge fewer than cells."""
    s = set(cells)
    edges = sum(1 for c in cells for n in _neighbours(c)[1::2] if n in s)
    return edges == len(cells) - 1


def _solvable(cells: Set[Cell], starts: Tuple[Cell, ...], goals: Tuple[Cell, ...],
              vanish: bool) -> bool:
    """Breadth-first search over the agents' configurations (None: an agent that left)."""
    def settle(conf: Tuple[Optional[Cell], ...]) -> Tuple[Optional[Cell], ...]:
        if not vanish:
            return conf
        return tuple(None if p == goals[k] else p for k, p in enumerate(conf))

    def done(conf: Tuple[Optional[Cell], ...]) -> bool:
        return all(p is None or p == goals[k] for k, p in enumerate(conf))

    first = settle(starts)
    seen = {first}
    todo = deque([first])
    while todo:
        conf = todo.popleft()
        if done(conf):
            return True
        taken = {p for p in conf if p is not None}
        for k, p in enumerate(conf):
            if p is None:
                continue
            for n in _neighbours(p):
                if n in cells and n not in taken:
                    nxt = settle(conf[:k] + (n,) + conf[k + 1:])
                    if nxt not in seen:
                        seen.add(nxt)
                        todo.append(nxt)
    return False
