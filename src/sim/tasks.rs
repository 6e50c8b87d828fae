//! Where a lifelong (`restart`) robot goes next: the task stream.
//!
//! Throughput is goals reached per step, so the rule that draws the next goal decides
//! how far robots travel and where they crowd. Three rules:
//!
//! - [`TaskStream::Component`], POGEMA's default on maps without pools: a free cell of
//!   the robot's connected area, not its own cell and not another robot's goal (the
//!   simulator's behaviour before task streams existed; every other rule is opt-in).
//! - [`TaskStream::Pool`], POGEMA's rule on maps with target cells (`$` in its grid
//!   strings, `possible_targets_xy`): a pool cell other than the robot's own, uniformly
//!   (`generate_from_possible_targets` in CognitiveAISystems/pogema). pogema-benchmark's
//!   `wfi_warehouse` numbers use it.
//! - [`TaskStream::Errands`], a warehouse's errands: a robot that reached a pick cell
//!   beside a rack (a shelf) next goes to a station, one that reached a station next goes
//!   to a shelf, each drawn uniformly (never the cell it stands on). This is the
//!   alternation of RHCR's sorting-centre system (Li et al., "Lifelong Multi-Agent Path
//!   Finding in Large-Scale Warehouses", AAAI 2021; `SortingSystem::update_goal_locations`
//!   in Jiaoyang-Li/RHCR: an induct station, then an eject location, then a station
//!   again), with the station drawn at random instead of by RHCR's queue-aware cost; it
//!   is the fetch-and-deliver pattern of the League of Robot Runners' fulfilment
//!   warehouses, whose task files list errands in that spirit (its `Competition Setup`).
//!   Goals may coincide: many robots deliver to one station.
//! - [`TaskStream::RoundRobin`], the League of Robot Runners' 2023 rule (`roundrobin`,
//!   [`super::RoundRobin`]): each robot's next task is the next card of a fixed list dealt
//!   round the fleet. A task is finished only after a move, so a robot that starts on its
//!   first task finishes it at step 1, not at step 0.

use super::error::SimError;
use crate::grid::{Cell, Grid};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// The rule that draws a lifelong robot's next goal (module docs).
// Externally tagged: the store's snapshots are bincode, which reads no internal tags.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskStream {
    /// A cell of the robot's connected area (POGEMA's default).
    #[default]
    Component,
    /// A cell of a fixed pool (POGEMA's `possible_targets_xy`), as cell indices.
    Pool { targets: Vec<u32> },
    /// Shelves and stations in turn, as sorted cell indices.
    Errands {
        shelves: Vec<u32>,
        stations: Vec<u32>,
    },
    /// LoRR 2023's `roundrobin` task rule (last, so that stored snapshots keep their tags).
    RoundRobin(super::round_robin::RoundRobin),
}

impl TaskStream {
    /// Whether a robot standing on its goal before any move has reached it (LoRR checks
    /// tasks only after a move).
    pub(super) fn counts_at_start(&self) -> bool {
        !matches!(self, TaskStream::RoundRobin(_))
    }

    /// POGEMA's target pool: every cell free and on the map, at least one.
    pub fn pool(grid: &Grid, targets: &[Cell]) -> Result<TaskStream, SimError> {
        Ok(TaskStream::Pool {
            targets: cells(grid, targets, "target")?,
        })
    }

    /// A warehouse's errands: shelves (pick cells) and stations, each free, at least one.
    pub fn errands(
        grid: &Grid,
        shelves: &[Cell],
        stations: &[Cell],
    ) -> Result<TaskStream, SimError> {
        Ok(TaskStream::Errands {
            shelves: cells(grid, shelves, "shelf")?,
            stations: cells(grid, stations, "station")?,
        })
    }
}

fn cells(grid: &Grid, list: &[Cell], what: &'static str) -> Result<Vec<u32>, SimError> {
    if list.is_empty() {
        return Err(SimError::NoTaskCells(what));
    }
    let mut out = Vec::with_capacity(list.len());
    for &c in list {
        if !grid.contains(c) {
            return Err(SimError::Outside { what, cell: c });
        }
        if grid.blocked_at(c) {
            return Err(SimError::Blocked { what, cell: c });
        }
        out.push(grid.idx(c));
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// A uniform draw from `from` other than `here` (`here` itself when it is all there is).
pub(super) fn draw_other(rng: &mut impl Rng, from: &[u32], here: u32) -> u32 {
    let k = rng.random_range(0..from.len());
    if from[k] != here || from.len() == 1 {
        from[k]
    } else {
        // Redraw among the others: skip `here` by drawing from len - 1 slots.
        let j = rng.random_range(0..from.len() - 1);
        if j >= k {
            from[j + 1]
        } else {
            from[j]
        }
    }
}
