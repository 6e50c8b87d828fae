//! The learned policy's part of a step: the agents in policy mode go through the network,
//! in one batch, or under a step budget in batches that each must fit before the
//! resolution starts (the first batch, before the network's cost is known, measures it).

use super::{budget, Deadlines, Hybrid, Reason};
use crate::grid::Action;
use crate::learned::ActionProbs;
use crate::learned::PolicyError;
use crate::sim::FleetObs;
use std::time::Instant;

impl Hybrid {
    /// Runs `agents` through the network (their draws into `actions` and `probs` where
    /// they are in policy mode) and returns those the budget left out, for the caller to
    /// give the planner's move.
    pub(super) fn network(
        &mut self,
        obs: &FleetObs,
        mut agents: Vec<usize>,
        deadlines: Option<Deadlines>,
        reasons: &[Reason],
        actions: &mut [Action],
        probs: &mut [Option<ActionProbs>],
    ) -> Result<Vec<usize>, PolicyError> {
        let Some(d) = deadlines else {
            self.infer(obs, &agents, reasons, actions, probs)?;
            return Ok(Vec::new());
        };
        let mut done = 0;
        let mut rotated = false;
        while done < agents.len() {
            let measured = self.budget.estimates.network_measured();
            if measured && !rotated {
                // Which agents go first rotates from step to step.
                let rest = &mut agents[done..];
                let turn = (self.stats.steps as usize).wrapping_mul(7919) % rest.len();
                rest.rotate_left(turn);
                rotated = true;
            }
            let most = if measured {
                budget::MAX_BATCH
            } else {
                budget::FIRST_BATCH
            };
            let want = (agents.len() - done).min(most);
            let t = Instant::now();
            let room = self.budget.estimates.network_room(t, d.resolve, want);
            if room == 0 {
                break;
            }
            self.infer(obs, &agents[done..done + room], reasons, actions, probs)?;
            let ms = t.elapsed().as_secs_f64() * 1e3;
            self.budget.estimates.learn(0.0, 0, ms, room);
            done += room;
        }
        Ok(agents.split_off(done))
    }

    /// The network's draw for `agents` (in policy mode: their proposal and the
    /// probabilities the ranking breaks ties with).
    fn infer(
        &mut self,
        obs: &FleetObs,
        agents: &[usize],
        reasons: &[Reason],
        actions: &mut [Action],
        probs: &mut [Option<ActionProbs>],
    ) -> Result<(), PolicyError> {
        if agents.is_empty() {
            return Ok(());
        }
        if let Some(adviser) = self.adviser.as_mut() {
            let advice = adviser.advise(obs);
            for &i in agents {
                if reasons[i].is_policy() {
                    let a = advice[i];
                    actions[i] = a;
                    probs[i] = Some(super::adviser::advice_probs(a));
                }
            }
            self.stats.policy_inferences += agents.len() as u64;
            return Ok(());
        }
        let guide: Vec<ActionProbs> = if self.cfg.guidance != 1.0 {
            agents.iter().map(|&i| self.guide(obs, i)).collect()
        } else {
            Vec::new()
        };
        let out = self
            .brain
            .decide_guided(&self.fleet.knowledge, obs, agents, &guide)?;
        for (k, &i) in agents.iter().enumerate() {
            if reasons[i].is_policy() {
                actions[i] = out[k].0;
                probs[i] = Some(out[k].1);
            }
        }
        self.stats.policy_inferences += agents.len() as u64;
        Ok(())
    }
}
