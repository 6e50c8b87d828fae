//! What the simulator refuses: a world that does not hold together, a fleet change onto a
//! cell that cannot take it, a delay model that cannot be. Each carries what a caller needs
//! to say which input was wrong.

use crate::grid::Cell;
use crate::maps::MapError;

/// Everything the simulator can refuse.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The instance itself is not solvable as given (see [`crate::maps::Instance::validate`]).
    #[error(transparent)]
    Instance(#[from] MapError),
    /// A stored world whose parts disagree (lengths, cells off the map).
    #[error("inconsistent world state")]
    Inconsistent,
    /// A stored world with two active agents on one cell.
    #[error("two active agents share a cell")]
    SharedCell,
    /// A scripted map change off the map.
    #[error("dynamic event at step {step}: cell {cell} is outside the map")]
    EventOutside { step: u32, cell: Cell },
    /// A start, goal or cell off the map; `what` names it (`start`, `goal`, `cell`).
    #[error("{what} {cell} is outside the map")]
    Outside { what: &'static str, cell: Cell },
    /// A start or goal on an obstacle.
    #[error("{what} {cell} is a blocked cell")]
    Blocked { what: &'static str, cell: Cell },
    /// A new agent's start where another agent stands.
    #[error("start {0} is taken by another agent")]
    StartTaken(Cell),
    /// A change to an agent that was removed.
    #[error("the agent was removed")]
    Removed,
    /// A new goal for an agent that finished on a cell somebody else took since.
    #[error("the agent finished at {0} and another agent stands there now")]
    FinishedCellTaken(Cell),
    /// A delay probability outside `[0, 1)`.
    #[error("the delay probability must be in [0, 1), got {0}")]
    DelayOutOfRange(f64),
    /// A task stream (`restart` goals) with an empty list of cells; names the list.
    #[error("the task stream has no {0} cell")]
    NoTaskCells(&'static str),
    /// More robots to freeze than the fleet has.
    #[error("cannot freeze {freeze} robots of {agents}")]
    TooManyFrozen { freeze: usize, agents: usize },
}
