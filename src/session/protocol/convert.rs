//! Conversions between the wire types of `chs-api` and the engine's types. This file
//! exists so that the rest of the session never spells out a field-by-field mapping: the
//! protocol and the engine name the same things (cells, reasons, settings) with types of
//! their own, and each pair meets here once, mostly as `From` impls.

use crate::grid::{Cell, Dims, Grid};
use crate::hybrid::{self, HybridConfig};
use crate::knowledge::{self, CellState, Delta};
use crate::learned::brain;
use crate::sim::{self, CollisionSystem, SimConfig};
use chs_api as api;

impl From<api::Pos> for Cell {
    fn from(p: api::Pos) -> Cell {
        Cell::new(p.row, p.col)
    }
}

impl From<Cell> for api::Pos {
    fn from(c: Cell) -> api::Pos {
        api::Pos::new(c.row, c.col)
    }
}

impl From<&api::CellUpdate> for Cell {
    fn from(c: &api::CellUpdate) -> Cell {
        Cell::new(c.row, c.col)
    }
}

/// A cell change of the wire as a change of the shared map (cell indices on `dims`).
pub(super) fn delta_of(dims: Dims, c: &api::CellUpdate) -> Delta {
    Delta {
        cell: dims.idx(Cell::from(c)),
        blocked: c.blocked,
    }
}

/// A change of the shared map as a cell change of the wire.
pub(super) fn update_of(dims: Dims, d: &Delta) -> api::CellUpdate {
    let c = dims.cell(d.cell);
    api::CellUpdate {
        row: c.row,
        col: c.col,
        blocked: d.blocked,
    }
}

impl From<hybrid::Reason> for api::Reason {
    fn from(r: hybrid::Reason) -> api::Reason {
        match r {
            hybrid::Reason::Dstar => api::Reason::Dstar,
            hybrid::Reason::Crowded => api::Reason::Crowded,
            hybrid::Reason::Loop => api::Reason::Loop,
            hybrid::Reason::NoPath => api::Reason::NoPath,
            hybrid::Reason::Stall => api::Reason::Stall,
        }
    }
}

impl From<api::Reason> for hybrid::Reason {
    fn from(r: api::Reason) -> hybrid::Reason {
        match r {
            api::Reason::Dstar => hybrid::Reason::Dstar,
            api::Reason::Crowded => hybrid::Reason::Crowded,
            api::Reason::Loop => hybrid::Reason::Loop,
            api::Reason::NoPath => hybrid::Reason::NoPath,
            api::Reason::Stall => hybrid::Reason::Stall,
        }
    }
}

impl From<hybrid::Reason> for api::Mode {
    fn from(r: hybrid::Reason) -> api::Mode {
        match r {
            hybrid::Reason::Dstar => api::Mode::Planner,
            hybrid::Reason::Crowded | hybrid::Reason::Loop | hybrid::Reason::NoPath => {
                api::Mode::Policy
            }
            hybrid::Reason::Stall => api::Mode::Fallback,
        }
    }
}

/// The mode and the reason the wire reports for a decision's reason.
pub(super) fn mode_of(r: hybrid::Reason) -> (api::Mode, api::Reason) {
    (r.into(), r.into())
}

/// Who chose a decision's executed action: the conflict resolution where it overrode the
/// agent's own proposal, else the agent's planner or policy; and the reason.
pub(super) fn chooser_of(d: &hybrid::Decision) -> (api::Mode, api::Reason) {
    let (mode, reason) = mode_of(d.reason);
    (
        if d.shielded {
            api::Mode::Inheritance
        } else {
            mode
        },
        reason,
    )
}

impl From<api::OnTarget> for sim::OnTarget {
    fn from(t: api::OnTarget) -> sim::OnTarget {
        match t {
            api::OnTarget::Finish => sim::OnTarget::Finish,
            api::OnTarget::Nothing => sim::OnTarget::Nothing,
            api::OnTarget::Restart => sim::OnTarget::Restart,
        }
    }
}

impl From<api::Collision> for CollisionSystem {
    fn from(c: api::Collision) -> CollisionSystem {
        match c {
            api::Collision::Priority => CollisionSystem::Priority,
            api::Collision::BlockBoth => CollisionSystem::BlockBoth,
            api::Collision::Soft => CollisionSystem::Soft,
        }
    }
}

impl From<api::KnowledgeMode> for knowledge::KnowledgeMode {
    fn from(m: api::KnowledgeMode) -> knowledge::KnowledgeMode {
        match m {
            api::KnowledgeMode::Full => knowledge::KnowledgeMode::Full,
            api::KnowledgeMode::Shared => knowledge::KnowledgeMode::Shared,
            api::KnowledgeMode::Local => knowledge::KnowledgeMode::Local,
        }
    }
}

impl From<api::Sampling> for brain::Sampling {
    fn from(s: api::Sampling) -> brain::Sampling {
        match s {
            api::Sampling::Sample => brain::Sampling::Sample,
            api::Sampling::Argmax => brain::Sampling::Argmax,
        }
    }
}

/// A budget's fallbacks on the wire.
impl From<crate::fleet::Fallbacks> for api::BudgetFallbacks {
    fn from(f: crate::fleet::Fallbacks) -> api::BudgetFallbacks {
        api::BudgetFallbacks {
            budgeted_steps: f.budgeted_steps,
            cut_steps: f.cut_steps,
            kept_plan: f.kept_plan,
            no_plan: f.no_plan,
            no_network: f.no_network,
            flow_postponed: f.flow_postponed,
            swap_skipped: f.swap_skipped,
        }
    }
}

/// A logged step's fallbacks, put back when the step is replayed.
impl From<&api::BudgetFallbacks> for crate::fleet::Fallbacks {
    fn from(f: &api::BudgetFallbacks) -> crate::fleet::Fallbacks {
        crate::fleet::Fallbacks {
            budgeted_steps: f.budgeted_steps,
            cut_steps: f.cut_steps,
            kept_plan: f.kept_plan,
            no_plan: f.no_plan,
            no_network: f.no_network,
            flow_postponed: f.flow_postponed,
            swap_skipped: f.swap_skipped,
        }
    }
}

/// The hybrid's settings a session's configuration asks for (the rest are defaults).
impl From<&api::SessionConfig> for HybridConfig {
    fn from(cfg: &api::SessionConfig) -> HybridConfig {
        HybridConfig {
            crowd_range: cfg.crowd_range,
            crowd_threshold: cfg.crowd_threshold as usize,
            loop_detection: cfg.loop_detection,
            shield: cfg.shield,
            inherit: cfg.shield,
            crowd_policy: match cfg.crowd_policy {
                api::CrowdPolicy::Planner => hybrid::CrowdPolicy::Planner,
                api::CrowdPolicy::Learned => hybrid::CrowdPolicy::Learned,
            },
            sampling: cfg.sampling.into(),
            step_budget_ms: cfg.step_budget_ms,
            ..HybridConfig::default()
        }
    }
}

/// The simulator's settings for a simulated session on `grid` (`max_steps`: absent is the
/// simulator's default for the map's size, 0 is no limit).
pub(super) fn sim_config(cfg: &api::SessionConfig, grid: &Grid) -> SimConfig {
    let max_steps = match cfg.max_steps {
        None => sim::default_max_steps(grid.dims().width.max(grid.dims().height)),
        Some(0) => u32::MAX,
        Some(m) => m,
    };
    SimConfig {
        obs_radius: cfg.obs_radius,
        on_target: cfg.on_target.into(),
        collision: cfg.collision.into(),
        max_steps,
        seed: cfg.seed,
    }
}

/// A known cell in the wire's alphabet (`.` free, `#` blocked, `?` unknown).
pub(super) fn known_char(s: CellState) -> char {
    match s {
        CellState::Free => '.',
        CellState::Blocked => '#',
        CellState::Unknown => '?',
    }
}

/// A map's rows in the wire's alphabet (`.` free, `#` blocked).
pub(super) fn hash_rows(grid: &Grid) -> Vec<String> {
    grid.to_ascii_rows()
        .iter()
        .map(|r| r.replace('@', "#"))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reasons_go_both_ways_and_name_their_mode() {
        for r in [
            hybrid::Reason::Dstar,
            hybrid::Reason::Crowded,
            hybrid::Reason::Loop,
            hybrid::Reason::NoPath,
        ] {
            let (mode, wire) = mode_of(r);
            assert_eq!(hybrid::Reason::from(wire), r);
            let dstar = r == hybrid::Reason::Dstar;
            assert_eq!(mode == api::Mode::Planner, dstar, "{r:?}");
            let d = |shielded| hybrid::Decision {
                action: crate::grid::Action::Wait,
                reason: r,
                shielded,
            };
            assert_eq!(chooser_of(&d(false)).0, mode);
            assert_eq!(chooser_of(&d(true)).0, api::Mode::Inheritance);
        }
    }

    #[test]
    fn cells_and_deltas_keep_their_coordinates() {
        let grid =
            Grid::from_bool_rows(&[vec![false; 4], vec![false, true, false, false]]).unwrap();
        let dims = grid.dims();
        let u = api::CellUpdate {
            row: 1,
            col: 2,
            blocked: true,
        };
        let d = delta_of(dims, &u);
        assert_eq!(d.cell, dims.idx(Cell::new(1, 2)));
        assert_eq!(update_of(dims, &d), u);
        assert_eq!(
            api::Pos::from(Cell::from(api::Pos::new(3, 4))),
            api::Pos::new(3, 4)
        );
        assert_eq!(hash_rows(&grid), vec!["....", ".#.."]);
    }

    #[test]
    fn max_steps_zero_is_no_limit() {
        let grid = Grid::from_bool_rows(&[vec![false; 3]]).unwrap();
        let mut cfg = api::SessionConfig {
            max_steps: Some(0),
            ..Default::default()
        };
        assert_eq!(sim_config(&cfg, &grid).max_steps, u32::MAX);
        cfg.max_steps = Some(7);
        assert_eq!(sim_config(&cfg, &grid).max_steps, 7);
        cfg.max_steps = None;
        assert_eq!(sim_config(&cfg, &grid).max_steps, sim::default_max_steps(3));
    }
}
