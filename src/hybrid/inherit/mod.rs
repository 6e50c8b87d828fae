//! Priority inheritance among neighbours (beyond the paper): the joint action of a step is
//! resolved by PIBT over each agent's own ranking of its five options, instead of turning
//! every conflicting move into a wait.
//!
//! The rankings come from the caller (the hybrid's [`super::Ranking`]: by default progress
//! on the agent's plan with the network's or uniform random ties, as PIBT ranks; or the
//! agent's own choice first). Priorities are PIBT's: the time since the agent got its
//! current goal (0 while it stands on it, so that a robot parked on its goal yields to
//! those still on their way), ties broken by a fixed random draw per agent, so the order
//! is stable from step to step (two agents in a corridor do not take turns pushing each
//! other back) and an agent's priority only grows until it reaches its goal, so nobody
//! waits forever. When
//! an agent wants a cell that another occupies, that agent inherits the priority and must
//! move out of the way (or the first agent tries its next option). The result has no
//! vertex or swap conflict and never enters a cell that the mover knows blocked (the
//! learned-policy variant of this is CS-PIBT, Veerapaneni et al. 2024). Following a leader
//! that moves away is allowed.
//!
//! For executors that move agents one at a time (POGEMA's `priority`), the same escapes as
//! the engine's PIBT, each switchable: no cycle is planned (a move that would close one
//! is skipped); a move the executor refused is retried first at the next step when its
//! cell is free (`retry`); after [`crate::planners::STALL_STEPS`] steps without an arrival
//! the priorities are drawn again (`reshuffle`); and where arrived agents leave the map,
//! the priority is the time since the goal minus the distance to it (`vanish`), so the
//! agent nearer its goal decides first. An agent that does not arrive still has a priority
//! of at least its time since the goal minus the longest distance on the map, which grows
//! every step, so nobody waits forever.
//!
//! With a [`Terrain`] (each agent's map and distances), the engine's swap technique too
//! (`swap`): an agent whose way ahead is a corridor that the agent in it must come out of
//! backs off to a branch behind and pulls that agent along, instead of pushing it back in
//! every step (a livelock when, say, the goal is at the end of a dead end that another
//! agent must leave first).

use crate::grid::{Action, Cell, Dims};
use crate::planners::{
    break_cycles, Corridors, FollowRule, Options, PriorityInheritance, Rules, View,
};

const NONE: u32 = View::NONE;

/// What the swap technique reads beyond the ranked options: each agent's map and its
/// distances to its goal on that map.
pub trait Terrain {
    /// Whether `cell` is blocked on the map that `agent` plans on.
    fn blocked(&self, agent: usize, cell: u32) -> bool;
    /// The agent's distance from `cell` to its goal on its map (`u32::MAX`: unreachable).
    fn distance(&self, agent: usize, cell: u32) -> u32;
    /// Whether there is time left for a swap test (the step budget, see
    /// [`super::budget`]); asked before each one.
    fn in_time(&self) -> bool {
        true
    }
}

/// Reusable state: the one PIBT's reservations, the priorities and how long each agent has
/// been held back.
#[derive(Clone, Debug, Default)]
pub struct Inheritance {
    pibt: PriorityInheritance,
    /// Scratch occupancy for carrying the plan out in index order.
    exec: Vec<u32>,
    held: Vec<u32>,
    age: Vec<u32>,
    goals: Vec<Cell>,
    goal_idx: Vec<u32>,
    tie: Vec<u64>,
    round: u64,
    /// Whether the executor carries out cycles of agents (only `soft` does).
    pub cycles: bool,
    /// Whether the executor moves agents one at a time in index order (POGEMA's
    /// `priority`): then an agent can follow only a lower-index agent out of its cell,
    /// and a move into a higher-index agent's cell is refused. The plan is made as if
    /// following were free (so a robot of high priority still pushes a later robot out
    /// of its way), then carried out in index order here: a move the order refuses is
    /// answered as a wait, so every announced move is executed, and it is retried first
    /// at the next step (`retry`), when the cell has been vacated.
    pub index_order: bool,
    /// Under `index_order`, the plan knows the order where it is sure of the refusal
    /// ([`Rules::index_order`]): nobody is planned into the cell of a higher-index agent
    /// that leaves anyway (someone who can follow it gets the cell), and an agent that
    /// pushes a higher-index agent away waits. Set for lifelong fleets only: on
    /// wfi_warehouse (seeds 1000-1031) it took 128 / 192 robots from 2.68 / 2.64 goals a
    /// step to 3.00 / 3.36 with the late moves ranked last, but where every robot has one
    /// goal it cost 20x20 / 30 % / 64 agents SR 1.00 -> 0.98 and EL 98.0 -> 100.2 (seeds
    /// 7000-7099; 40x40 / 30 % / 128: SR 0.97 -> 0.99, EL 141.7 -> 139.9).
    pub knows_order: bool,
    /// Whether the executor refuses every move into a cell occupied at the start of the
    /// step (`block_both`): then no agent is planned into one.
    pub never_follow: bool,
    /// Arrived agents leave the map (`on_target = finish`): the agent nearer its goal
    /// decides first, since it is soon out of everyone's way.
    pub vanish: bool,
    /// Retry first a move the executor refused at the previous step (see
    /// [`crate::planners::Pibt::with_retry`]).
    pub retry: bool,
    /// Draw new priorities after [`crate::planners::STALL_STEPS`] steps without an arrival.
    pub reshuffle: bool,
    /// The swap technique (as in the engine's PIBT, Okumura's LaCAM3): an agent whose way
    /// ahead is a corridor that the agent in it must come through backs off to a branch
    /// behind and lets it pass. Needs a [`Terrain`].
    pub swap: bool,
    /// Agents resolved before the priority order, neither retried nor swapped: those the
    /// never-stuck fallback drives (their one option is the plan's next cell). Set by the
    /// caller before [`Inheritance::resolve`]; shorter than the fleet means `false`.
    pub urgent: Vec<bool>,

    /// Agents whose first choice was overridden, over the lifetime.
    pub interventions: u64,
}

/// An agent's options in the inheritance: its own ranking (its own cell added last when
/// missing), reversed by distance when the swap technique backs it off.
struct Ranked<'a> {
    dims: Dims,
    ranked: &'a [Vec<u32>],
    terrain: Option<&'a dyn Terrain>,
    urgent: &'a [bool],
    goals: &'a [u32],
    swap: bool,
    vanish: bool,
}

impl Options for Ranked<'_> {
    fn rank(&mut self, i: usize, view: View<'_>) -> (Vec<u32>, Option<usize>) {
        let here = view.pos[i];
        let mut options = self.ranked[i].clone();
        if !options.contains(&here) {
            options.push(here);
        }
        crate::planners::station::keep_out_of_held_goal(&mut options, i, self.goals, view.occ_now);
        let urgent = self.urgent.get(i).copied().unwrap_or(false);
        let swap_with = match self.terrain {
            Some(t) if self.swap && !urgent && t.in_time() => {
                let partner = Corridors {
                    dims: self.dims,
                    blocked: |u| t.blocked(i, u),
                    dist: |k: usize, u: u32| t.distance(k, u),
                    occ_now: view.occ_now,
                    next: view.next,
                    goals: self.goals,
                    vanish: self.vanish,
                    occupied_dead_ends: true,
                }
                .swap_partner(view.pos, i, options[0]);
                if partner.is_some() {
                    // Back off: the farthest from the goal first (unreachable cells last),
                    // the reverse of a ranking by distance, as in the engine's PIBT.
                    options.sort_by_key(|&c| t.distance(i, c).wrapping_add(1));
                    options.reverse();
                }
                partner
            }
            _ => None,
        };
        (options, swap_with)
    }
}

impl Inheritance {
    /// A resolver for an executor that does (`soft`) or does not (`priority`,
    /// `block_both`, `simultaneous`) carry out cycles of agents.
    pub fn new(cycles: bool) -> Self {
        Inheritance {
            cycles,
            retry: true,
            reshuffle: true,
            swap: true,
            ..Default::default()
        }
    }

    /// Resolves one step. `ranked[i]` lists agent `i`'s options best first (cells it may
    /// enter, its own cell included; blocked cells already removed); `dist[i]` is its
    /// estimated distance to its goal (`u32::MAX` when unknown); `terrain`, when given,
    /// enables the swap technique. Returns the actions and, per agent, whether its first
    /// choice was overridden.
    #[allow(clippy::too_many_arguments)]
    pub fn resolve(
        &mut self,
        dims: Dims,
        positions: &[Cell],
        goals: &[Cell],
        active: &[bool],
        ranked: &[Vec<Cell>],
        dist: &[u32],
        terrain: Option<&dyn Terrain>,
    ) -> (Vec<Action>, Vec<bool>) {
        let n = positions.len();
        self.age_one_step(dims, positions, goals, active);
        let pos: Vec<u32> = positions.iter().map(|c| dims.idx(*c)).collect();
        let ranked: Vec<Vec<u32>> = ranked
            .iter()
            .map(|r| r.iter().map(|c| dims.idx(*c)).collect())
            .collect();
        let live = || (0..n).filter(|&i| active[i]);
        self.pibt.rules = Rules {
            cycles: self.cycles,
            follow: match self.never_follow {
                true => FollowRule::Never,
                false => FollowRule::Any,
            },
            push_when_refused: false,
            index_order: self.index_order && self.knows_order,
        };
        self.pibt.begin(dims.len(), &pos, live());
        let order = self.order(positions, goals, active, dist);
        if self.retry {
            let urgent = &self.urgent;
            self.pibt.retry_refused(dims, &pos, &order, |i, want| {
                !urgent.get(i).copied().unwrap_or(false) && ranked[i].contains(&want)
            });
        }
        let mut opts = Ranked {
            dims,
            ranked: &ranked,
            terrain,
            urgent: &self.urgent,
            goals: &self.goal_idx,
            swap: self.swap,
            vanish: self.vanish,
        };
        for &i in &order {
            if self.pibt.next()[i] == NONE {
                self.pibt.plan(&mut opts, &pos, i);
            }
        }
        if !self.cycles {
            let mut next = self.pibt.joint(&pos, active);
            break_cycles(&mut next, &pos, active);
            self.pibt.replace(&next, active);
        }
        let sent = self.pibt.joint(&pos, active);
        self.pibt.record(&pos, &sent);
        if self.index_order {
            self.carry_out_in_index_order(dims.len(), &pos, active);
        }
        self.pibt.end(&pos, order.iter().copied());
        self.answer(dims, positions, &pos, &ranked, &order)
    }

    /// The priorities one step on: PIBT's time since the agent got its goal (0 while it
    /// stands on it or is new), each agent's fixed random tie-break drawn first.
    fn age_one_step(&mut self, dims: Dims, positions: &[Cell], goals: &[Cell], active: &[bool]) {
        let n = positions.len();
        self.held.resize(n, 0);
        while self.age.len() < n {
            let k = self.tie.len() as u64;
            // A fixed pseudo-random tie-break per agent (splitmix64 of its index).
            self.tie.push(mix(k.wrapping_add(GOLDEN)));
            self.age.push(0);
            self.goals.push(goals[self.goals.len()]);
        }
        self.goal_idx.clear();
        self.goal_idx.extend(goals.iter().map(|g| dims.idx(*g)));
        for i in 0..n {
            if !active[i] || self.goals[i] != goals[i] || positions[i] == goals[i] {
                // A new goal, or standing on it: PIBT's priority starts again (an agent
                // parked on its goal yields to everyone still on the way, who may push it
                // aside; it gains priority again once it is off its goal).
                self.age[i] = 0;
                self.goals[i] = goals[i];
            } else {
                self.age[i] += 1;
            }
        }
        self.round += 1;
    }

    /// The active agents in priority order: the fallback's agents first, then by age
    /// (less the distance where arrived agents leave), then by tie-break. A fleet without
    /// an arrival for STALL_STEPS steps repeats a livelock that its fixed order keeps
    /// alive: its priorities are drawn again.
    fn order(
        &mut self,
        positions: &[Cell],
        goals: &[Cell],
        active: &[bool],
        dist: &[u32],
    ) -> Vec<usize> {
        let mut order: Vec<usize> = (0..positions.len()).filter(|&i| active[i]).collect();
        let arrived = order.iter().any(|&i| positions[i] == goals[i]);
        if self.pibt.stalled(order.len(), arrived) && self.reshuffle {
            for &i in &order {
                self.tie[i] = mix(self.tie[i] ^ self.round.wrapping_mul(GOLDEN));
                self.age[i] = (self.tie[i] % 100) as u32;
            }
        }
        let (age, tie, vanish, urgent) = (&self.age, &self.tie, self.vanish, &self.urgent);
        let key = |i: usize| {
            let d = if vanish && dist[i] != u32::MAX {
                dist[i] as i64
            } else {
                0
            };
            (
                urgent.get(i).copied().unwrap_or(false),
                age[i] as i64 - d,
                tie[i],
            )
        };
        order.sort_by_key(|&i| std::cmp::Reverse(key(i)));
        order
    }

    /// The actions of the plan and, per agent, whether its first choice was overridden
    /// (counted in the interventions and the held-back counts).
    fn answer(
        &mut self,
        dims: Dims,
        positions: &[Cell],
        pos: &[u32],
        ranked: &[Vec<u32>],
        order: &[usize],
    ) -> (Vec<Action>, Vec<bool>) {
        let n = positions.len();
        let mut actions = vec![Action::Wait; n];
        let mut overridden = vec![false; n];
        for &i in order {
            let next = self.pibt.next()[i];
            actions[i] = Action::between(positions[i], dims.cell(next)).unwrap_or(Action::Wait);
            let first = ranked[i].first().copied().unwrap_or(pos[i]);
            if next != first {
                overridden[i] = true;
                self.interventions += 1;
                self.held[i] += 1;
            } else if next != pos[i] {
                self.held[i] = 0;
            }
        }
        (actions, overridden)
    }

    /// Carries the plan out as an executor that moves agents one at a time in index order
    /// does: a move succeeds only into a cell empty at that moment. A refused move becomes
    /// a wait (and so does a move behind it); its reservation is dropped.
    fn carry_out_in_index_order(&mut self, cells: usize, pos: &[u32], active: &[bool]) {
        if self.exec.len() != cells {
            self.exec = vec![NONE; cells];
        }
        let live = || (0..pos.len()).filter(|&i| active[i]);
        for i in live() {
            self.exec[pos[i] as usize] = i as u32;
        }
        for i in live() {
            let (from, to) = (pos[i], self.pibt.next()[i]);
            if to == from {
                continue;
            }
            if self.exec[to as usize] == NONE {
                self.exec[from as usize] = NONE;
                self.exec[to as usize] = i as u32;
            } else {
                self.pibt.hold(i, from);
            }
        }
        for i in live() {
            self.exec[self.pibt.next()[i] as usize] = NONE;
        }
    }
}

const GOLDEN: u64 = 0x9e37_79b9_7f4a_7c15;

/// splitmix64's finaliser: a fixed pseudo-random draw from `z`.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests;
