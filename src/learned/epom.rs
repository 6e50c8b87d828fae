//! `epom`: the learned policy alone drives every agent at every step (the ablation that
//! shows what the network can do without D* Lite).

use super::brain::{Brain, Sampling};
use super::encode::ObstacleSource;
use super::net::PolicyNet;
use crate::fleet::{FleetError, FleetPolicy, PolicySetup, PolicyStats};
use crate::grid::Action;
use crate::knowledge::FleetKnowledge;
use crate::sim::FleetObs;
use std::sync::Arc;

/// `epom`: the learned policy alone drives every agent at every step (the ablation that
/// shows what the network can do without D* Lite).
pub struct EpomPolicy {
    knowledge: FleetKnowledge,
    brain: Brain,
    active: Vec<usize>,
}

impl EpomPolicy {
    pub fn new(
        setup: &PolicySetup,
        model: Arc<dyn PolicyNet>,
        obstacles: ObstacleSource,
        sampling: Sampling,
    ) -> Result<Self, FleetError> {
        Ok(EpomPolicy {
            knowledge: FleetKnowledge::new(setup.share, setup.dims, setup.agents, setup.known)?,
            brain: Brain::new(model, obstacles, sampling, setup.seed, setup.agents),
            active: Vec::new(),
        })
    }
}

impl FleetPolicy for EpomPolicy {
    fn name(&self) -> &'static str {
        "epom"
    }
    fn act(&mut self, obs: &FleetObs, actions: &mut Vec<Action>) {
        while self.knowledge.agents() < obs.len() {
            self.knowledge.add_agent();
        }
        self.knowledge.observe(obs);
        self.knowledge.share(obs.step, &obs.positions, &obs.active);
        actions.clear();
        actions.resize(obs.len(), Action::Wait);
        self.active.clear();
        for i in 0..obs.len() {
            let _ = self.knowledge.take_changes(i);
            if obs.active[i] {
                self.active.push(i);
            } else {
                self.brain.reset(i);
            }
        }
        match self.brain.decide(&self.knowledge, obs, &self.active) {
            Ok(out) => {
                for (k, &i) in self.active.iter().enumerate() {
                    actions[i] = out[k].0;
                }
            }
            Err(e) => tracing::error!("epom: policy inference failed, all agents wait: {e}"),
        }
    }
    fn stats(&self) -> PolicyStats {
        PolicyStats {
            expansions: 0,
            traffic: self.knowledge.traffic(),
            memory_bytes: self.knowledge.bytes() as u64,
            ..PolicyStats::default()
        }
    }
}
