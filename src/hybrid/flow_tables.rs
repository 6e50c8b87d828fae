//! The ranking's contraflow tables, one per agent ([`FlowTables`]).
//!
//! A flow table ([`super::flow`]) holds only the cells its agent can reach before it is
//! rebuilt (a search that stops once they are settled), is rebuilt every `refresh` steps
//! (the agents in turn, spread by index over those steps) or when the goal changes, since
//! the traffic it weighs changes every step, and is not used while the view is newer than
//! it (rebuilding every agent's table whenever its view flipped a cell, at every step while
//! the map is being discovered, made the step 7x slower on 80x80).

use super::flow::FlowField;
use crate::distance::{Around, ContraflowSearch};
use crate::fleet::DStarFleet;

/// The most cells of flow tables rebuilt in one step (each table counted as the whole map).
/// On a 40x40 map this never binds; on a 256x256 map it allows 16 tables a step, so a
/// table is refreshed less often than asked, and an agent without a current table ranks
/// by D* Lite's costs until its turn comes.
const STEP_FLOW_CELLS: usize = 1 << 20;

/// The most a flow table's disc reaches from the cell it was built at (a `refresh` above
/// it rebuilds a table once its agent has walked this far).
const MAX_FLOW_RADIUS: u32 = 32;

/// One agent's contraflow table: for which goal and view epoch it was built, and the step
/// from which it is due for a rebuild.
#[derive(Clone, Debug)]
struct FlowTable {
    goal: u32,
    epoch: u64,
    due: u64,
    around: Around,
}

/// The step after `step` at which agent `i`'s first table is due: the agents' turns are
/// spread over the `refresh` steps by index (agent `i` at the steps `s` with
/// `s % refresh == i % refresh`), so that a fleet whose tables were all built together, at
/// its first step, does not rebuild them all together again every `refresh` steps (on 64 x 64
/// with 128 agents that made every fourth step 3-4 ms instead of 1). A first table lives
/// between 1 and `refresh` steps; the later ones `refresh` steps from when they are built.
fn due_after(step: u64, refresh: u64, i: usize) -> u64 {
    let refresh = refresh.max(1);
    let phase = i as u64 % refresh;
    let next = step + 1;
    next + (phase + refresh - next % refresh) % refresh
}

/// The contraflow tables of the ranking, one per agent, with this step's rebuild budget.
/// A table holds the exact contraflow distances of the cells that its agent can stand on
/// or step to before its next rebuild (within `refresh` of where it was built), from a
/// search that stops once those are settled ([`ContraflowSearch::around`]).
#[derive(Clone, Debug, Default)]
pub struct FlowTables {
    tables: Vec<Option<FlowTable>>,
    search: ContraflowSearch,
    step: u64,
    budget: usize,
    /// The step budget's deadline for rebuilds: a rebuild that would not end before it,
    /// by the average rebuild time, is postponed.
    deadline: Option<std::time::Instant>,
    /// Average rebuild time, milliseconds.
    build_ms: f64,
    /// Tables due for a rebuild and postponed by the deadline, since the last
    /// [`FlowTables::take_postponed`].
    postponed: u64,
    /// Tables built over the lifetime.
    pub builds: u64,
}

impl FlowTables {
    /// Starts step `step`: the rebuild budget is full again.
    pub fn begin_step(&mut self, step: u64) {
        self.step = step;
        self.budget = STEP_FLOW_CELLS;
        self.deadline = None;
    }

    /// This step's deadline for rebuilds (the step budget), `None` for none.
    pub fn set_deadline(&mut self, deadline: Option<std::time::Instant>) {
        self.deadline = deadline;
    }

    /// How many rebuilds [`FlowTables::stop_rebuilds`] postponed since the last call.
    pub fn take_postponed(&mut self) -> u64 {
        std::mem::take(&mut self.postponed)
    }

    /// Agent `i`'s contraflow distances to `goal` on its view, for an agent at `here`:
    /// rebuilt when the goal changed, the table is due (see [`due_after`]) or `here` is near
    /// the edge of what it covers, budget permitting, but not when the view flips a cell. `None` while the table is
    /// older than the agent's view or does not cover `here` and its neighbours (or there is
    /// none and the budget is spent): the caller then ranks by D* Lite's costs, which are
    /// current, until the next rebuild.
    pub fn table(
        &mut self,
        fleet: &DStarFleet,
        flow: &FlowField,
        refresh: u64,
        i: usize,
        goal: u32,
        here: u32,
    ) -> Option<&Around> {
        let step = self.step;
        let radius = (refresh.min(MAX_FLOW_RADIUS as u64) as u32).max(1);
        // Covers `here` and every open neighbour of it (the ball holds every cell within
        // `radius` moves of its centre).
        let covers = |t: &FlowTable| t.around.depth(here).is_some_and(|d| d < radius);
        let fresh = self
            .tables
            .get(i)
            .and_then(Option::as_ref)
            .is_some_and(|t| t.goal == goal && step < t.due && covers(t));
        let cells = fleet.knowledge.view(i).dims().len();
        let late = !fresh
            && self.deadline.is_some_and(|d| {
                std::time::Instant::now() + std::time::Duration::from_secs_f64(self.build_ms / 1e3)
                    >= d
            });
        if late {
            self.postponed += 1;
        }
        if !fresh && !late && self.budget >= cells {
            if self.tables.len() <= i {
                self.tables.resize_with(i + 1, || None);
            }
            let first = self.tables[i].is_none();
            let mut around = self.tables[i].take().map(|t| t.around).unwrap_or_default();
            let view = fleet.knowledge.view(i);
            let t0 = std::time::Instant::now();
            let done =
                self.search
                    .around(view, goal, flow, here, radius, &mut around, self.deadline);
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            // Charged a whole map, as when a table was one (this bounds the step).
            self.budget -= cells;
            if done.is_none() {
                // Out of time half-way: no table until a later step rebuilds it, and no
                // more rebuilds in this one.
                self.postponed += 1;
                self.deadline = Some(t0);
                return None;
            }
            self.build_ms = match self.builds {
                0 => ms,
                _ => self.build_ms + 0.1 * (ms - self.build_ms),
            };
            self.tables[i] = Some(FlowTable {
                goal,
                epoch: fleet.view_epoch(i),
                // The first table's life is cut to the agent's turn; later ones keep
                // the turn they are built at.
                due: if first {
                    due_after(step, refresh, i)
                } else {
                    step + refresh
                },
                around,
            });
            self.builds += 1;
        }
        let epoch = fleet.view_epoch(i);
        self.tables
            .get(i)
            .and_then(Option::as_ref)
            .filter(|t| t.goal == goal && t.epoch == epoch && covers(t))
            .map(|t| &t.around)
    }

    /// Forgets agent `i`'s table (it left or got a new goal).
    pub fn forget(&mut self, i: usize) {
        if let Some(t) = self.tables.get_mut(i) {
            *t = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fleet::PolicySetup;
    use crate::grid::Cell;
    use crate::hybrid::terrain::tests::{step_and_observe, walled};
    use crate::maps::{parse_ascii, Instance};
    use crate::sim::{Env, SimConfig};

    #[test]
    fn flow_tables_follow_the_refresh_and_the_goal_not_the_view() {
        let (mut env, mut fleet, goal, start) = walled();
        let flow = FlowField::new(1.0, 0.95);
        let mut tables = FlowTables::default();
        let k = crate::distance::FLOW_SCALE;
        let at_start = |tables: &mut FlowTables, fleet: &DStarFleet, step, goal| {
            tables.begin_step(step);
            tables
                .table(fleet, &flow, 4, 0, goal, start)
                .expect("within budget")
                .get(start)
                .expect("reachable")
        };
        assert_eq!(at_start(&mut tables, &fleet, 0, goal), 3 * k);
        // The view flips two wall cells: the table is not rebuilt before it is 4 steps old,
        // and until then it is not used either (the caller falls back to D* Lite).
        env.step(&[crate::grid::Action::Down]);
        step_and_observe(&env, &mut fleet);
        tables.begin_step(1);
        assert!(tables.table(&fleet, &flow, 4, 0, goal, start).is_none());
        assert_eq!(tables.builds, 1);
        assert_eq!(at_start(&mut tables, &fleet, 4, goal), 7 * k);
        assert_eq!(tables.builds, 2);
        // A new goal is searched for at once.
        let other = fleet.knowledge.view(0).dims().idx(Cell::new(0, 6));
        assert_eq!(at_start(&mut tables, &fleet, 5, other), 6 * k);
        assert_eq!(tables.builds, 3);
    }

    #[test]
    fn rebuilds_are_spread_over_the_refresh_period_by_agent() {
        // Agent i is due at the steps s with s % 4 == i % 4, always after the build step.
        for i in 0..8 {
            let mut at = 0;
            let mut dues = Vec::new();
            for _ in 0..3 {
                at = due_after(at, 4, i);
                dues.push(at);
            }
            let first = if i % 4 == 0 { 4 } else { (i % 4) as u64 };
            assert_eq!(dues, [first, first + 4, first + 8], "agent {i}");
        }
        // Built off its phase (a new goal at step 5), agent 1 is due at its next phase step.
        assert_eq!(due_after(5, 4, 1), 9);
        assert_eq!(due_after(6, 4, 1), 9);
        // Every step is some agent's turn, and refresh 1 rebuilds everyone every step.
        let due: std::collections::BTreeSet<u64> = (0..4).map(|i| due_after(0, 4, i)).collect();
        assert_eq!(due.into_iter().collect::<Vec<_>>(), [1, 2, 3, 4]);
        assert!((0..5).all(|i| due_after(7, 1, i) == 8));
    }

    #[test]
    fn a_fleet_rebuilds_its_flow_tables_one_turn_at_a_time() {
        // Four agents standing still on an open floor, all tables built at step 0: then one
        // rebuild a step (agents 1, 2, 3, 0, 1, ...), not four every fourth step.
        let grid = parse_ascii("........\n........\n........\n........").unwrap();
        let dims = grid.dims();
        let starts: Vec<Cell> = (0..4).map(|c| Cell::new(0, 2 * c)).collect();
        let goals: Vec<Cell> = (0..4).map(|c| Cell::new(3, 2 * c + 1)).collect();
        let inst = Instance {
            grid,
            starts: starts.clone(),
            goals: goals.clone(),
        };
        let env = Env::new(&inst, SimConfig::default()).unwrap();
        let setup = PolicySetup {
            dims,
            collision: SimConfig::default().collision,
            on_target: SimConfig::default().on_target,
            agents: 4,
            share: Default::default(),
            known: None,
            seed: 0,
        };
        let mut fleet = DStarFleet::new(&setup).unwrap();
        step_and_observe(&env, &mut fleet);
        let flow = FlowField::new(1.0, 0.95);
        let mut tables = FlowTables::default();
        let mut per_step = Vec::new();
        for step in 0..=8 {
            tables.begin_step(step);
            let before = tables.builds;
            for i in 0..4 {
                let (g, h) = (dims.idx(goals[i]), dims.idx(starts[i]));
                assert!(
                    tables.table(&fleet, &flow, 4, i, g, h).is_some(),
                    "agent {i} at step {step}"
                );
            }
            per_step.push(tables.builds - before);
        }
        assert_eq!(per_step, [4, 1, 1, 1, 1, 1, 1, 1, 1]);
    }
}
