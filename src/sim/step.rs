//! One step of the world: the joint action checked against the map, its conflicts
//! counted, failed moves held, the collision system's resolution carried out; then the
//! arrivals and the scripted map changes (`Env`'s own, in `mod.rs`).

use super::{Env, StepOutcome, NONE};
use crate::grid::{Action, Passability};

impl Env {
    /// Executes one joint action (`actions[i]` for agent `i`; inactive agents are ignored).
    // Agent indices address several parallel arrays here; iterators would obscure that.
    #[allow(clippy::needless_range_loop)]
    pub fn step(&mut self, actions: &[Action]) -> StepOutcome {
        self.step_failing(actions, &[])
    }

    /// [`Env::step`] where the agents marked in `failed` (a robot's late start, a blocked
    /// sensor, an e-stop; shorter than the fleet means the rest did not fail) do not move
    /// whatever they were asked. The conflicts are counted on the actions asked for.
    pub fn step_failing(&mut self, actions: &[Action], failed: &[bool]) -> StepOutcome {
        assert_eq!(actions.len(), self.pos.len(), "one action per agent");
        let mut outcome = StepOutcome::default();
        if self.is_done() {
            return outcome;
        }
        let dims = self.grid.dims();
        self.active_ids.clear();
        for (i, &action) in actions.iter().enumerate() {
            if !self.active[i] {
                continue;
            }
            self.active_ids.push(i as u32);
            let p = self.pos[i];
            let t = match dims.step(p, action) {
                Some(t) if !self.grid.is_blocked(t) => t,
                _ => {
                    self.m.obstacle_bumps += 1;
                    p
                }
            };
            self.want[i] = t;
        }
        self.count_conflicts();
        for &a in &self.active_ids {
            let a = a as usize;
            if failed.get(a).copied().unwrap_or(false) && self.want[a] != self.pos[a] {
                self.m.failed_moves += 1;
                self.want[a] = self.pos[a];
            }
        }
        self.m.collisions += self.resolver.resolve(
            self.cfg.collision,
            &self.active_ids,
            &self.pos,
            &self.want,
            &mut self.out,
        );
        for &a in &self.active_ids {
            let a = a as usize;
            if self.want[a] != self.pos[a] && self.out[a] == self.pos[a] {
                self.m.blocked_moves += 1;
            }
            self.occ[self.pos[a] as usize] = NONE;
        }
        for &a in &self.active_ids {
            let a = a as usize;
            self.pos[a] = self.out[a];
            debug_assert_eq!(
                self.occ[self.pos[a] as usize], NONE,
                "collision system let two agents share a cell"
            );
            self.occ[self.pos[a] as usize] = a as u32;
        }
        self.step += 1;
        self.settle_arrivals(&mut outcome);
        self.apply_events(&mut outcome);
        outcome
    }

    fn count_conflicts(&mut self) {
        let mut vertex = 0;
        let mut swap = 0;
        for &a in &self.active_ids {
            let t = self.want[a as usize] as usize;
            vertex += self.claims[t] as u64;
            self.claims[t] += 1;
        }
        for &a in &self.active_ids {
            let a = a as usize;
            self.claims[self.want[a] as usize] = 0;
            let (p, t) = (self.pos[a], self.want[a]);
            if t != p {
                let b = self.occ[t as usize];
                if b != NONE && (b as usize) > a && self.want[b as usize] == p {
                    swap += 1;
                }
            }
        }
        self.m.vertex_conflicts += vertex;
        self.m.swap_conflicts += swap;
        self.m.conflicts += vertex + swap;
    }
}
