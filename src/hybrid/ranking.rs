//! Each agent's ranked options for the inheritance ([`Ranking`]), and which agents in
//! policy mode the network can help at all.
//!
//! Under [`Ranking::Progress`] an agent's options are ordered by progress class, then (with
//! [`HybridConfig::graded`]) by the distance to the goal they leave it at, then free cells
//! first, and only the remaining ties are drawn, from the network's probabilities in
//! policy mode. The keys are computed before inference, so that an agent whose best class
//! has a single option (the network cannot change its first choice) need not go through
//! the network ([`HybridConfig::network_ties_only`]).

use super::{Hybrid, HybridConfig, Ranking};
use crate::distance::FLOW_SCALE;
use crate::grid::{Action, Cell, Dims, Passability};
use crate::learned::ActionProbs;
use crate::motion::{self, Command, Heading};
use crate::sim::FleetObs;

/// One option of an agent under [`Ranking::Progress`]: progress class (-1 a step nearer
/// the goal, 0 staying, 1 a step away or unknown), late (under `priority`: a higher-index
/// agent stands there, so the move cannot be carried out in this step), the distance to
/// the goal from the cell it leads to when graded (0 when not: then the class alone
/// orders), taken (someone stands there who will still be there when this agent moves),
/// the move and the cell. A rotating robot ([`FleetObs::headings`]) also counts the
/// quarter turns the move needs first, each a step: its options order by progress plus
/// turns, then by progress (a turn towards the goal before a wait).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Key {
    progress: i32,
    turns: i32,
    late: bool,
    near: u64,
    taken: bool,
    action: Action,
    cell: u32,
}

/// What orders an agent's options before the draw, best first.
type Class = (i32, i32, bool, u64, bool);

impl Key {
    /// What orders the options before the draw: best first. Among the moves of one
    /// progress class a late one comes after the others however near it leads (graded
    /// lifelong fleets under `priority`: wfi_warehouse, seeds 1000-1031), since it costs
    /// a step's wait; without grading `late` is `taken` and orders as before. Without
    /// turns (grid motion) the first two entries are equal and order as before.
    fn class(&self) -> Class {
        (
            self.progress + self.turns,
            self.progress,
            self.late,
            self.near,
            self.taken,
        )
    }
}

/// Whether the best (progress, distance, taken) class of `keys` holds two or more options:
/// the only case in which the network's tie-break decides the agent's first choice.
pub(super) fn best_class_tied(keys: &[Key]) -> bool {
    let Some(best) = keys.iter().map(Key::class).min() else {
        return false;
    };
    keys.iter().filter(|k| k.class() == best).count() > 1
}

/// The move of the first option of `keys`' best class (waiting when there is none).
pub(super) fn best_action(keys: &[Key]) -> Action {
    keys.iter()
        .min_by_key(|k| k.class())
        .map_or(Action::Wait, |k| k.action)
}

impl Hybrid {
    /// Per-action weights of [`HybridConfig::guidance`] for agent `i`: `w^(c(here) -
    /// c(next))` with `c` the D* Lite cost-to-goal on its knowledge (1 where unknown).
    pub(super) fn guide(&self, obs: &FleetObs, i: usize) -> ActionProbs {
        let mut g = [1.0f32; 5];
        let here = self.dims.idx(obs.positions[i]);
        let Some(c0) = self.fleet.cost_to_goal(i, obs.positions[i]) else {
            return g;
        };
        for a in Action::MOVES {
            if let Some(c) = self.dims.step(here, a) {
                if let Some(c1) = self.fleet.cost_to_goal(i, self.dims.cell(c)) {
                    let d = (c0 as i64 - c1 as i64).clamp(-1, 1) as i32;
                    g[a.index() as usize] = self.cfg.guidance.powi(d);
                }
            }
        }
        g
    }

    /// Agent `i`'s options that are on the map and not known blocked (waiting always).
    fn options(&self, obs: &FleetObs, i: usize) -> Vec<(Action, u32)> {
        let here = self.dims.idx(obs.positions[i]);
        let view = self.fleet.knowledge.view(i);
        Action::ALL
            .iter()
            .filter_map(|&a| self.dims.step(here, a).map(|c| (a, c)))
            .filter(|&(a, c)| a == Action::Wait || !view.is_blocked(c))
            .collect()
    }

    /// Agent `i`'s options with their [`Ranking::Progress`] keys (in [`Action::ALL`]
    /// order), its contraflow table built if due. `self.occ` must hold this step's
    /// positions. An `unplanned` agent (the step budget ran out before its first search)
    /// measures progress by the Manhattan distance, and builds no table. Graded
    /// ([`HybridConfig::graded`]) in lifelong fleets.
    pub(super) fn progress_keys(&mut self, obs: &FleetObs, i: usize, unplanned: bool) -> Vec<Key> {
        let here = self.dims.idx(obs.positions[i]);
        let opts = self.options(obs, i);
        let goal = self.dims.idx(obs.goals[i]);
        let table = if self.cfg.flow > 0.0 && !unplanned {
            self.rank.flow_tables.table(
                &self.fleet,
                &self.rank.flow,
                self.cfg.flow_refresh as u64,
                i,
                goal,
                here,
            )
        } else {
            None
        };
        let graded = self.rank.graded;
        let (fleet, dims) = (&self.fleet, self.dims);
        // The contraflow distance when there is a table, else D* Lite's cost (in the same
        // units, so that either compares exactly).
        let distance = |c: u32| -> Option<u64> {
            match table {
                Some(t) => t.get(c).map(u64::from),
                None if unplanned => Some(dims.manhattan(c, goal) as u64),
                None => fleet
                    .cost_to_goal(i, dims.cell(c))
                    .map(|d| d as u64 * FLOW_SCALE as u64),
            }
        };
        let d0 = distance(here);
        opts.iter()
            .map(|&(action, c)| {
                let to = if c == here { d0 } else { distance(c) };
                let progress = match (c == here, d0, to) {
                    (true, _, _) | (_, None, _) => 0,
                    (false, Some(_), None) => 1,
                    (false, Some(from), Some(to)) => to.cmp(&from) as i32,
                };
                // Under `priority` an agent of lower index moves first, so following it
                // works and its cell counts as free.
                let o = self.occ[c as usize];
                let taken =
                    c != here && o != u32::MAX && !(self.rank.index_order && (o as usize) < i);
                // Graded: nearer first within the class, an unknown distance last.
                let near = if graded { to.unwrap_or(u64::MAX) } else { 0 };
                let turns = obs.headings.get(i).map_or(0, |&h| {
                    let held_up = graded as i32;
                    turning(dims, h, action, here, c, progress, held_up, &distance)
                });
                Key {
                    progress,
                    turns,
                    late: taken && self.rank.index_order,
                    near,
                    taken,
                    action,
                    cell: c,
                }
            })
            .collect()
    }

    /// Agent `i`'s options best first, by [`HybridConfig::ranking`]; `keys` are its
    /// [`Hybrid::progress_keys`] under [`Ranking::Progress`]. Known-blocked cells and
    /// cells off the map are left out; `self.occ` must hold this step's positions.
    pub(super) fn ranked_options(
        &mut self,
        obs: &FleetObs,
        i: usize,
        planned: Option<Cell>,
        policy: Option<(Action, ActionProbs)>,
        keys: Vec<Key>,
    ) -> Vec<Cell> {
        use rand::Rng;
        match (self.cfg.ranking, policy) {
            (Ranking::Progress | Ranking::Proposal, _) => {
                let mut keyed: Vec<(Class, f32, u32)> = keys
                    .into_iter()
                    .filter(|k| match policy {
                        Some((_, p)) => {
                            k.action == Action::Wait || p[k.action.index() as usize] > 0.0
                        }
                        None => true,
                    })
                    .map(|k| {
                        let u: f32 = self.rank.rng.random::<f32>().max(f32::MIN_POSITIVE);
                        // Gumbel-max: sorting by ln p + Gumbel noise draws the order from p.
                        let w = policy.map_or(0.0, |(_, p)| {
                            p[k.action.index() as usize].max(f32::MIN_POSITIVE).ln()
                        });
                        (k.class(), -(w - (-u.ln()).ln()), k.cell)
                    })
                    .collect();
                keyed.sort_by(|x, y| x.0.cmp(&y.0).then(x.1.total_cmp(&y.1)));
                let mut cells: Vec<Cell> = keyed.into_iter().map(|k| self.dims.cell(k.2)).collect();
                if let (Ranking::Proposal, Some((chosen, _))) = (self.cfg.ranking, policy) {
                    // The proposal first, if it is an option at all.
                    let here = obs.positions[i];
                    let want = self
                        .dims
                        .step(self.dims.idx(here), chosen)
                        .map(|c| self.dims.cell(c));
                    if let Some(k) = cells.iter().position(|&c| Some(c) == want) {
                        cells[..=k].rotate_right(1);
                    }
                }
                cells
            }
            (Ranking::Choice, Some((chosen, p))) => {
                let mut opts = self.options(obs, i);
                opts.retain(|&(a, _)| a == Action::Wait || p[a.index() as usize] > 0.0);
                opts.sort_by(|x, y| {
                    (y.0 == chosen)
                        .cmp(&(x.0 == chosen))
                        .then(p[y.0.index() as usize].total_cmp(&p[x.0.index() as usize]))
                });
                opts.into_iter().map(|(_, c)| self.dims.cell(c)).collect()
            }
            (Ranking::Choice, None) => {
                let mut opts = self.options(obs, i);
                let first = planned.map(|c| self.dims.idx(c));
                let cost = |c: u32| self.fleet.cost_to_goal(i, self.dims.cell(c));
                opts.sort_by_key(|&(_, c)| (Some(c) != first, cost(c).unwrap_or(u32::MAX)));
                opts.into_iter().map(|(_, c)| self.dims.cell(c)).collect()
            }
        }
    }
}

/// What turning adds to the progress class of option `action` (to cell `to`) of a robot
/// at `here` facing `h`, so that the sum estimates the change of its cost to go on
/// (cell, heading) states: a cell's cost is its distance plus the quarter turns before the
/// robot faces a neighbour nearer the goal ([`facing`]). Driving ahead adds what that
/// count changes by from `here` to `to`; an option that needs a turn first turns in place
/// (the robot stays: its cell progress does not count), so its sum is what the turn
/// changes the count by (-1 for a turn towards the goal, like a step nearer); waiting
/// adds nothing. In a lifelong fleet (graded) a turn also costs `held_up`, the step it
/// holds up whoever is queued behind the robot: dense lifelong fleets keep their queues
/// moving forwards (wfi_warehouse seeds 1000-1007: 5 % to 8 % more throughput under either
/// execution; LoRR's EI23-random_600, 500 steps: 452 -> 658 errands); in the paper's
/// one-shot table it did not pay (40x40, 30 %, seeds 7000-7019, `priority` SR 0.95 -> 0.90
/// at 64 agents), so it stays off there.
#[allow(clippy::too_many_arguments)]
fn turning(
    dims: Dims,
    h: Heading,
    action: Action,
    here: u32,
    to: u32,
    progress: i32,
    held_up: i32,
    distance: &dyn Fn(u32) -> Option<u64>,
) -> i32 {
    let now = facing(dims, here, h, distance);
    match motion::toward(h, action) {
        Command::Wait => 0,
        Command::Forward => facing(dims, to, h, distance) - now,
        turn => facing(dims, here, h.after(turn), distance) - now - progress + held_up,
    }
}

/// Quarter turns before a robot at `x` facing `h` faces a neighbour nearer the goal (0
/// where none is: on the goal, or with no distance known).
fn facing(dims: Dims, x: u32, h: Heading, distance: &dyn Fn(u32) -> Option<u64>) -> i32 {
    let Some(dx) = distance(x) else { return 0 };
    Heading::ALL
        .iter()
        .filter(|d| {
            dims.step(x, d.forward())
                .and_then(distance)
                .is_some_and(|dy| dy < dx)
        })
        .map(|&d| h.turns_to(d) as i32)
        .min()
        .unwrap_or(0)
}

/// Whether agent `k`, in policy mode, goes through the network this step: always, unless
/// [`HybridConfig::network_ties_only`] (with the progress ranking and hidden state kept
/// on demand) finds that its best class has one option, so the draw cannot change its
/// first choice.
pub(super) fn needs_network(cfg: &HybridConfig, keys: Option<&[Key]>) -> bool {
    match keys {
        Some(k) if cfg.network_ties_only && cfg.ranking == Ranking::Progress => best_class_tied(k),
        _ => true,
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Hybrid, HybridConfig};
    use crate::fleet::PolicySetup;
    use crate::grid::{Action, Cell};
    use crate::knowledge::{KnowledgeMode, ShareConfig};
    use crate::learned::FixedNet;
    use crate::maps::{parse_ascii, Instance};
    use crate::sim::{CollisionSystem, Env, FleetObs, OnTarget, SimConfig};
    use std::sync::Arc;

    /// The first move of a lone lifelong agent at the top left of two lanes that meet at
    /// both ends, its goal at the far end of the bottom one, after a robot came left
    /// along the top lane: right and down both bring it nearer, but the way on from the
    /// right meets that traffic.
    fn first_move(graded: bool, on_target: OnTarget, seed: u64) -> Action {
        let grid = parse_ascii("......\n.####.\n......").unwrap();
        let dims = grid.dims();
        let inst = Instance {
            grid: grid.clone(),
            starts: vec![Cell::new(0, 0)],
            goals: vec![Cell::new(2, 5)],
        };
        let sim = SimConfig {
            obs_radius: 4,
            on_target,
            collision: CollisionSystem::Soft,
            max_steps: 8,
            seed,
        };
        let env = Env::new(&inst, sim).unwrap();
        let setup = PolicySetup {
            dims,
            collision: CollisionSystem::Soft,
            on_target,
            agents: 1,
            share: ShareConfig {
                mode: KnowledgeMode::Full,
                period: 1,
                range: None,
            },
            known: Some(&grid),
            seed,
        };
        let cfg = HybridConfig {
            graded,
            ..HybridConfig::default()
        };
        let mut h = Hybrid::new(&setup, Arc::new(FixedNet::shipped_shape()), cfg).unwrap();
        // One robot came left through the top lane a while ago: half a step more that way,
        // so that the move right still brings the agent nearer, only less.
        h.rank
            .flow
            .record(dims, &[dims.idx(Cell::new(0, 3))], &[Action::Left]);
        for _ in 0..14 {
            h.rank.flow.record(dims, &[], &[]);
        }
        let mut obs = FleetObs::default();
        env.observe(&mut obs);
        let mut actions = Vec::new();
        h.step(&obs, &mut actions).unwrap();
        actions[0]
    }

    #[test]
    fn graded_options_take_the_lane_without_oncoming_traffic() {
        for seed in 0..16 {
            assert_eq!(
                first_move(true, OnTarget::Restart, seed),
                Action::Down,
                "seed {seed}"
            );
        }
        // By progress class alone both forward moves tie, and the draw takes either.
        let ungraded: Vec<Action> = (0..16)
            .map(|seed| first_move(false, OnTarget::Restart, seed))
            .collect();
        assert!(ungraded.contains(&Action::Right) && ungraded.contains(&Action::Down));
        // Where every robot has one goal, options are ranked as before.
        for on_target in [OnTarget::Finish, OnTarget::Nothing] {
            let once: Vec<Action> = (0..16)
                .map(|seed| first_move(true, on_target, seed))
                .collect();
            assert!(once.contains(&Action::Right), "{on_target:?}");
        }
    }
}
