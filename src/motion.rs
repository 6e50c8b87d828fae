//! Robots that turn: headings, the rotation actions of the League of Robot Runners, and
//! how a joint move on the grid becomes a joint action of turning robots.
//!
//! Under [`Motion::Grid`] (POGEMA's model, the default) a robot moves to any of its four
//! neighbours in one step. Under [`Motion::Rotate`] (LoRR's `ActionModelWithRotate`) a
//! robot has a [`Heading`] and four [`Command`]s: `forward` one cell the way it faces,
//! `turn_cw`, `turn_ccw` (a quarter turn in place, one step each) and `wait`.
//!
//! Planning stays on cells: the planners choose each robot's next cell (ranking the moves
//! along its heading first, since a turn costs a step), and [`realize`] turns that joint
//! move into commands. A robot whose next cell lies the way it faces drives; one that
//! must turn first turns and stays, and every robot that was to enter a cell whose robot
//! now stays waits too (a cascade along the queue). Staying is always safe, so the
//! commands are collision-free whenever the joint move was, under any execution: in
//! index order (`priority`), all at once (`soft`), or with `after` dependencies.

use crate::grid::{Action, Cell, Dims};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// How robots move: on the grid in four directions, or turning in place first.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Motion {
    /// POGEMA's model: `up`, `down`, `left`, `right`, `wait`; no heading.
    #[default]
    Grid,
    /// LoRR's model: a heading, `forward`, `turn_cw`, `turn_ccw`, `wait`.
    Rotate,
}

impl Motion {
    /// The wire name (`grid`, `rotate`).
    pub fn name(self) -> &'static str {
        match self {
            Motion::Grid => "grid",
            Motion::Rotate => "rotate",
        }
    }
}

/// Where a rotating robot faces. North is up the map (row − 1), east is right.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Heading {
    #[default]
    #[serde(rename = "N")]
    North,
    #[serde(rename = "E")]
    East,
    #[serde(rename = "S")]
    South,
    #[serde(rename = "W")]
    West,
}

impl Heading {
    /// Clockwise from north.
    pub const ALL: [Heading; 4] = [Heading::North, Heading::East, Heading::South, Heading::West];

    /// The heading of a move (`None` for `wait`).
    pub fn of(action: Action) -> Option<Heading> {
        match action {
            Action::Up => Some(Heading::North),
            Action::Right => Some(Heading::East),
            Action::Down => Some(Heading::South),
            Action::Left => Some(Heading::West),
            Action::Wait => None,
        }
    }

    /// The grid move that `forward` makes.
    pub fn forward(self) -> Action {
        match self {
            Heading::North => Action::Up,
            Heading::East => Action::Right,
            Heading::South => Action::Down,
            Heading::West => Action::Left,
        }
    }

    /// Clockwise index: 0 north, 1 east, 2 south, 3 west.
    fn index(self) -> u8 {
        self as u8
    }

    fn from_index(i: u8) -> Heading {
        Heading::ALL[(i % 4) as usize]
    }

    /// A quarter turn clockwise.
    pub fn cw(self) -> Heading {
        Heading::from_index(self.index() + 1)
    }

    /// A quarter turn counter-clockwise.
    pub fn ccw(self) -> Heading {
        Heading::from_index(self.index() + 3)
    }

    /// Quarter turns from `self` to `other`: 0, 1 or 2.
    pub fn turns_to(self, other: Heading) -> u32 {
        let d = (other.index() + 4 - self.index()) % 4;
        d.min(4 - d) as u32
    }

    /// The heading after `command`.
    pub fn after(self, command: Command) -> Heading {
        match command {
            Command::TurnCw => self.cw(),
            Command::TurnCcw => self.ccw(),
            Command::Forward | Command::Wait => self,
        }
    }

    /// The wire name (`N`, `E`, `S`, `W`).
    pub fn name(self) -> &'static str {
        match self {
            Heading::North => "N",
            Heading::East => "E",
            Heading::South => "S",
            Heading::West => "W",
        }
    }

    /// LoRR's orientation index: 0 east, 1 south, 2 west, 3 north.
    pub fn lorr_index(self) -> u8 {
        (self.index() + 3) % 4
    }

    /// The heading of LoRR's orientation index `i` (0 east, 1 south, 2 west, 3 north).
    pub fn from_lorr_index(i: u8) -> Option<Heading> {
        (i < 4).then(|| Heading::from_index(i + 1))
    }
}

/// One action of a rotating robot, with LoRR's indices: `0 forward, 1 turn_cw,
/// 2 turn_ccw, 3 wait`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Command {
    Forward = 0,
    TurnCw = 1,
    TurnCcw = 2,
    #[default]
    Wait = 3,
}

impl Command {
    /// LoRR's index (`FW`, `CR`, `CCR`, `W`).
    pub fn index(self) -> u8 {
        self as u8
    }

    /// The wire name (`forward`, `turn_cw`, `turn_ccw`, `wait`).
    pub fn name(self) -> &'static str {
        match self {
            Command::Forward => "forward",
            Command::TurnCw => "turn_cw",
            Command::TurnCcw => "turn_ccw",
            Command::Wait => "wait",
        }
    }

    /// LoRR's output letter (`F`, `R`, `C`, `W`).
    pub fn lorr_letter(self) -> char {
        match self {
            Command::Forward => 'F',
            Command::TurnCw => 'R',
            Command::TurnCcw => 'C',
            Command::Wait => 'W',
        }
    }

    /// The grid move this command makes for a robot facing `heading` (`wait` unless it
    /// drives).
    pub fn movement(self, heading: Heading) -> Action {
        match self {
            Command::Forward => heading.forward(),
            _ => Action::Wait,
        }
    }
}

/// Quarter turns a robot facing `heading` needs before it can make `want` (0 for `wait`).
pub fn turns_for(heading: Heading, want: Action) -> u32 {
    Heading::of(want).map_or(0, |h| heading.turns_to(h))
}

/// The first command towards `want` for a robot facing `heading`: `forward` when it faces
/// that way, else the turn towards it (clockwise for a half turn), `wait` for `wait`.
pub fn toward(heading: Heading, want: Action) -> Command {
    match Heading::of(want) {
        None => Command::Wait,
        Some(h) if h == heading => Command::Forward,
        Some(h) if h == heading.ccw() => Command::TurnCcw,
        Some(_) => Command::TurnCw,
    }
}

/// The commands that carry out the joint move `actions` (conflict-free under the
/// execution it was planned for) for robots at `positions` facing `headings`; `actions`
/// becomes the grid move each robot makes (`wait` for a robot that turns or waits).
/// Inactive robots (`active[i]` false) wait and hold no cell. A robot told to wait turns
/// towards the move it `wanted` (when given: the planner's first choice before the
/// conflicts were resolved) instead: it keeps its cell either way, and it can go as soon
/// as the way is free.
pub fn realize(
    dims: Dims,
    positions: &[Cell],
    active: &[bool],
    headings: &[Heading],
    actions: &mut [Action],
    wanted: &[Action],
) -> Vec<Command> {
    let n = actions.len();
    let mut commands: Vec<Command> = (0..n)
        .map(|i| match active.get(i) {
            Some(true) => match (actions[i], wanted.get(i)) {
                // Held: the turn towards the wish, if it needs one.
                (Action::Wait, Some(&w)) => match toward(headings[i], w) {
                    Command::Forward => Command::Wait,
                    turn => turn,
                },
                (a, _) => toward(headings[i], a),
            },
            _ => Command::Wait,
        })
        .collect();
    // Who is to enter each cell (the joint move gives each cell one at most).
    let mut entering: HashMap<u32, usize> = HashMap::with_capacity(n);
    for i in 0..n {
        if commands[i] == Command::Forward {
            if let Some(t) = dims.step(dims.idx(positions[i]), actions[i]) {
                entering.insert(t, i);
            }
        }
    }
    // Everyone who stays holds their cell: the robot queued to enter it waits, and so on.
    let mut staying: Vec<usize> = (0..n)
        .filter(|&i| active.get(i) == Some(&true) && commands[i] != Command::Forward)
        .collect();
    while let Some(k) = staying.pop() {
        if let Some(j) = entering.remove(&dims.idx(positions[k])) {
            if commands[j] == Command::Forward {
                commands[j] = Command::Wait;
                staying.push(j);
            }
        }
    }
    for i in 0..n {
        actions[i] = commands[i].movement(headings.get(i).copied().unwrap_or_default());
    }
    commands
}

/// Turns every robot as its command says, except the robots marked in `failed` (they did
/// nothing this step; shorter than the fleet means the rest did not fail). Returns the
/// quarter turns made.
pub fn turn(headings: &mut [Heading], commands: &[Command], failed: &[bool]) -> u64 {
    let mut turns = 0;
    for (i, (h, &c)) in headings.iter_mut().zip(commands).enumerate() {
        if !failed.get(i).copied().unwrap_or(false) {
            let turned = h.after(c);
            turns += (turned != *h) as u64;
            *h = turned;
        }
    }
    turns
}

#[cfg(test)]
mod tests;
