//! PIBT's recursion and its reservations ([`PriorityInheritance`]), with what it is
//! parameterised by: where an agent's options come from ([`Options`]) and what the
//! executor carries out ([`Rules`], [`FollowRule`]). See the folder's `mod.rs`.

use super::escape::{closes_cycle, RefusedMoves, StallClock, NONE, PHANTOM};
use crate::grid::Dims;

/// Which moves into a currently occupied cell the executor can carry out, so that PIBT
/// proposes only joint moves that the collision system will not refuse.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FollowRule {
    /// Following and cycles (the `soft` collision system; a real fleet's controller).
    #[default]
    Any,
    /// Only behind a lower index (the `priority` collision system moves agents in index
    /// order, so a higher index has not moved yet when a lower one wants its cell).
    LowerIndexOnly,
    /// Never into an occupied cell (`block_both`).
    Never,
}

impl FollowRule {
    #[inline]
    pub(crate) fn allows(self, mover: usize, occupant: usize) -> bool {
        match self {
            FollowRule::Any => true,
            FollowRule::LowerIndexOnly => occupant < mover,
            FollowRule::Never => false,
        }
    }
}

/// What the executor carries out, and what PIBT does where it would refuse a follow.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rules {
    /// Whether a cycle of agents, each moving into the next one's cell, is carried out
    /// (only `soft` does); otherwise no move that closes one is planned.
    pub cycles: bool,
    pub follow: FollowRule,
    /// Where the rule refuses to let an agent follow the occupant of the cell it wants:
    /// wait and push the occupant away now, keeping the cell free so that the agent moves
    /// in at the next step (the full-information planner), or try the next option.
    pub push_when_refused: bool,
    /// The executor moves agents one at a time in index order (POGEMA's `priority`) while
    /// the plan is made with [`FollowRule::Any`] (so that an agent of high priority still
    /// pushes a later one out of its way): a move into the cell of a higher-index agent is
    /// never carried out in this step. So such a cell is not planned for an agent when
    /// its occupant is planned to leave already (the cell is left to whoever may follow the
    /// occupant now, instead of standing empty for a step), and an agent that pushes a
    /// higher-index agent out of its cell waits, the cell kept free for it to move in at
    /// the next step (unless its own cell is wanted: then it is planned into the cell and
    /// the executor's refusal answers for it, as before).
    pub index_order: bool,
}

impl Default for Rules {
    fn default() -> Self {
        Rules {
            cycles: true,
            follow: FollowRule::Any,
            push_when_refused: false,
            index_order: false,
        }
    }
}

/// The step so far, as an [`Options`] source sees it when it ranks an agent's cells.
pub struct View<'a> {
    /// Every agent's cell at the start of the step.
    pub pos: &'a [u32],
    /// The agent standing on each cell ([`View::NONE`] for none).
    pub occ_now: &'a [u32],
    /// The cell each agent is planned into so far ([`View::NONE`]: not planned yet).
    pub next: &'a [u32],
}

impl View<'_> {
    /// No agent / no cell.
    pub const NONE: u32 = NONE;
}

/// Where an agent's options come from.
pub trait Options {
    /// Agent `i`'s cells to try, best first, its own cell among them; and, when the swap
    /// technique applies, the agent that comes through into `i`'s cell when `i` takes its
    /// first option.
    fn rank(&mut self, i: usize, view: View<'_>) -> (Vec<u32>, Option<usize>);
}

/// PIBT's state for one fleet: who stands where, who is planned where, the phantom
/// reservations, the refused moves of the last step and the stall clock. Reused from step
/// to step: a step is [`begin`](Self::begin), the priority order's [`plan`](Self::plan)
/// calls, then [`end`](Self::end).
#[derive(Clone, Debug, Default)]
pub struct PriorityInheritance {
    occ_now: Vec<u32>,
    occ_next: Vec<u32>,
    next: Vec<u32>,
    phantoms: Vec<u32>,
    pub rules: Rules,
    refused: RefusedMoves,
    stall: StallClock,
}

impl PriorityInheritance {
    pub fn new(rules: Rules) -> Self {
        PriorityInheritance {
            rules,
            ..Default::default()
        }
    }

    /// Starts a step on a map of `cells` cells: the `live` agents stand on `pos`, nobody is
    /// planned yet.
    pub fn begin(&mut self, cells: usize, pos: &[u32], live: impl Iterator<Item = usize>) {
        if self.occ_now.len() != cells {
            self.occ_now = vec![NONE; cells];
            self.occ_next = vec![NONE; cells];
        }
        self.next.clear();
        self.next.resize(pos.len(), NONE);
        for i in live {
            self.occ_now[pos[i] as usize] = i as u32;
        }
    }

    /// One step of the stall clock with `active` agents, `arrived` when one of them stands
    /// on its goal: true when the fleet has gone [`super::STALL_STEPS`] steps without an arrival,
    /// a livelock that its fixed priority order keeps alive (draw new priorities).
    pub fn stalled(&mut self, active: usize, arrived: bool) -> bool {
        self.stall.due(active, arrived)
    }

    /// Plans first, in `order`, each agent whose move the executor refused at the last
    /// step into that cell again, where it is free now and `admits(agent, cell)`: the push
    /// that the refused move was part of completes one step late instead of being planned
    /// and refused again (a livelock under `priority`).
    pub fn retry_refused(
        &mut self,
        dims: Dims,
        pos: &[u32],
        order: &[usize],
        admits: impl Fn(usize, u32) -> bool,
    ) {
        for &i in order {
            let Some(want) = self.refused.refused(dims, pos.len(), i, pos[i]) else {
                continue;
            };
            if admits(i, want)
                && self.occ_now[want as usize] == NONE
                && self.occ_next[want as usize] == NONE
            {
                self.reserve(i, want);
            }
        }
    }

    /// The agent standing on `cell` at the start of the step.
    pub fn occupant(&self, cell: u32) -> Option<usize> {
        let j = self.occ_now[cell as usize];
        (j != NONE).then_some(j as usize)
    }

    /// Whether `cell` is reserved for the next step (by an agent or a phantom).
    pub fn reserved(&self, cell: u32) -> bool {
        self.occ_next[cell as usize] != NONE
    }

    /// The cell each agent is planned into ([`View::NONE`]: not planned).
    pub fn next(&self) -> &[u32] {
        &self.next
    }

    /// The joint move so far: each live agent's planned cell, the others where they stand.
    pub fn joint(&self, pos: &[u32], live: &[bool]) -> Vec<u32> {
        (0..pos.len())
            .map(|i| if live[i] { self.next[i] } else { pos[i] })
            .collect()
    }

    /// Plans agent `i` into `cell` (a constraint or a retried move: no recursion).
    pub fn reserve(&mut self, i: usize, cell: u32) {
        self.occ_next[cell as usize] = i as u32;
        self.next[i] = cell;
    }

    /// Replaces the plan of the `live` agents by `next` (after breaking cycles).
    pub fn replace(&mut self, next: &[u32], live: &[bool]) {
        let live = || (0..next.len()).filter(|&i| live[i]);
        for i in live() {
            self.occ_next[self.next[i] as usize] = NONE;
            self.next[i] = next[i];
        }
        for i in live() {
            self.occ_next[self.next[i] as usize] = i as u32;
        }
    }

    /// Agent `i` (at `from`) waits after all: its reservation elsewhere is dropped.
    pub fn hold(&mut self, i: usize, from: u32) {
        let to = self.next[i] as usize;
        if self.occ_next[to] == i as u32 {
            self.occ_next[to] = NONE;
        }
        self.next[i] = from;
    }

    /// Remembers what the step sent each agent to (`sent`), for the refused moves of the
    /// next step.
    pub fn record(&mut self, pos: &[u32], sent: &[u32]) {
        self.refused.record(pos, sent);
    }

    /// Ends the step of the `live` agents: every occupancy and reservation is released.
    pub fn end(&mut self, pos: &[u32], live: impl Iterator<Item = usize>) {
        for i in live {
            self.occ_now[pos[i] as usize] = NONE;
            if self.next[i] != NONE {
                self.occ_next[self.next[i] as usize] = NONE;
            }
        }
        for c in self.phantoms.drain(..) {
            self.occ_next[c as usize] = NONE;
        }
    }

    /// PIBT's recursion for agent `i`: its best option that is free, the agent in that
    /// cell planned next (it inherits the priority), the next option when that agent has
    /// nowhere to go. False when `i` has to stay where it is.
    pub fn plan<O: Options + ?Sized>(&mut self, opts: &mut O, pos: &[u32], i: usize) -> bool {
        let here = pos[i];
        let view = View {
            pos,
            occ_now: &self.occ_now,
            next: &self.next,
        };
        let (options, swap_with) = opts.rank(i, view);
        for (k, &c) in options.iter().enumerate() {
            if self.occ_next[c as usize] != NONE {
                continue;
            }
            let j = self.occ_now[c as usize];
            let other = j != NONE && j as usize != i;
            if other {
                match self.follow(opts, pos, i, j as usize) {
                    Follow::Yes => {}
                    Follow::No => continue,
                    Follow::Pushed => return true,
                }
            }
            self.reserve(i, c);
            if other && self.next[j as usize] == NONE && !self.plan(opts, pos, j as usize) {
                continue;
            }
            if let Some(j) = swap_with {
                // The agent in the corridor comes through into the cell this one leaves.
                if k == 0
                    && self.next[j] == NONE
                    && self.occ_next[here as usize] == NONE
                    && self.rules.follow.allows(j, i)
                {
                    self.reserve(j, here);
                }
            }
            return true;
        }
        self.reserve(i, here);
        false
    }

    /// Whether agent `i` may move into the cell of agent `j` (who stands there now).
    fn follow<O: Options + ?Sized>(
        &mut self,
        opts: &mut O,
        pos: &[u32],
        i: usize,
        j: usize,
    ) -> Follow {
        let here = pos[i];
        if self.next[j] == here {
            return Follow::No; // a swap conflict
        }
        if !self.rules.cycles && closes_cycle(&self.next, &self.occ_now, j, here) {
            return Follow::No; // a cycle the executor cannot carry out
        }
        let pushable = self.occ_next[here as usize] == NONE && self.next[j] == NONE;
        if self.rules.index_order && j > i {
            if self.next[j] != NONE {
                // j leaves, but before i's turn comes round i cannot enter: the cell
                // is for an agent that may follow j in this step.
                return Follow::No;
            }
            if pushable {
                return self.wait_and_push(opts, pos, i, j);
            }
        }
        if self.rules.follow.allows(i, j) {
            return Follow::Yes;
        }
        // The executor would refuse to let i follow j this step. If nobody needs i's
        // cell, i waits and pushes j away now.
        if self.rules.push_when_refused && pushable {
            return self.wait_and_push(opts, pos, i, j);
        }
        Follow::No
    }

    /// Agent `i` waits and pushes agent `j` out of its cell now, keeping that cell free
    /// so that `i` can move in at the next step.
    fn wait_and_push<O: Options + ?Sized>(
        &mut self,
        opts: &mut O,
        pos: &[u32],
        i: usize,
        j: usize,
    ) -> Follow {
        self.reserve(i, pos[i]);
        let c = pos[j];
        self.occ_next[c as usize] = PHANTOM;
        self.phantoms.push(c);
        self.plan(opts, pos, j);
        Follow::Pushed
    }
}

enum Follow {
    /// The move is allowed.
    Yes,
    /// Not this option.
    No,
    /// The agent waits; the occupant was pushed away.
    Pushed,
}
