//! The one place that names every fleet policy kind and builds it: the planners' fleets,
//! the learned policy alone and the hybrid. It sits above `fleet`, `learned` and `hybrid`
//! so that none of them has to know the others. The benchmark builds any kind by name
//! ([`build`]); the sessions need the hybrid itself (its state, its replay) and the dataset
//! writer the expert's next cells, so they get the concrete types ([`hybrid`],
//! [`expert`]).

use crate::fleet::{
    AStarReplanPolicy, DStarPolicy, FleetError, FleetPolicy, LacamPolicy, PibtPolicy, PolicySetup,
};
use crate::grid::Action;
use crate::hybrid::{Adviser, CrowdPolicy, Hybrid, HybridConfig, HybridError};
use crate::learned::{EpomPolicy, PolicyNet};
use crate::sim::FleetObs;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// The policies `chs bench --policy` accepts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum PolicyKind {
    Dstar,
    AstarReplan,
    Pibt,
    Lacam,
    /// The learned policy alone.
    Epom,
    /// The CHS hybrid: D* Lite, the learned policy when crowded / looping / no path, shield.
    Chs,
    /// Research, not a controller: `chs` with full-information LaCAM deciding wherever the
    /// network would (replanned from where the fleet stands), to measure what a network
    /// that imitated that expert perfectly could buy (`hybrid::Adviser`).
    ChsExpert,
    /// Research, as `chs-expert`, with full-information PIBT (one step at a time) as the
    /// expert.
    ChsPibt,
}

impl PolicyKind {
    pub fn name(self) -> &'static str {
        match self {
            PolicyKind::Dstar => "dstar",
            PolicyKind::AstarReplan => "astar-replan",
            PolicyKind::Pibt => "pibt",
            PolicyKind::Lacam => "lacam",
            PolicyKind::Epom => "epom",
            PolicyKind::Chs => "chs",
            PolicyKind::ChsExpert => "chs-expert",
            PolicyKind::ChsPibt => "chs-pibt",
        }
    }

    /// Whether the policy needs the learned model.
    pub fn needs_model(self) -> bool {
        matches!(
            self,
            PolicyKind::Epom | PolicyKind::Chs | PolicyKind::ChsExpert | PolicyKind::ChsPibt
        )
    }
}

/// What the learned kinds are built from, beside the fleet's [`PolicySetup`].
#[derive(Clone, Debug, Default)]
pub struct Learned {
    /// The policy network (required by `epom` and `chs`).
    pub net: Option<Arc<dyn PolicyNet>>,
    /// The hybrid controller's switches (for `chs`; `epom` reads sampling and obstacles).
    pub hybrid: HybridConfig,
}

/// Why a policy cannot be built.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BuildError {
    #[error("this policy needs the learned model (--model)")]
    NeedsModel,
    #[error(transparent)]
    Fleet(#[from] FleetError),
    #[error(transparent)]
    Hybrid(#[from] HybridError),
}

/// A full-information policy as the hybrid's adviser ([`PolicyKind::ChsExpert`],
/// [`PolicyKind::ChsPibt`]): its joint action for the step, computed once however many
/// batches of agents ask (a step budget splits the network's agents into batches, and a
/// policy acting twice on one step would take itself for stuck).
struct Expert {
    policy: Box<dyn FleetPolicy>,
    actions: Vec<Action>,
    step: Option<u32>,
}

impl Adviser for Expert {
    fn advise(&mut self, obs: &FleetObs) -> &[Action] {
        if self.step != Some(obs.step) {
            self.policy.act(obs, &mut self.actions);
            self.step = Some(obs.step);
        }
        &self.actions
    }
}

/// The hybrid controller itself (a session stores and replays it).
pub fn hybrid(
    setup: &PolicySetup,
    net: Arc<dyn PolicyNet>,
    cfg: HybridConfig,
) -> Result<Hybrid, BuildError> {
    Ok(Hybrid::new(setup, net, cfg)?)
}

/// The expert the learned policy imitates: full-information LaCAM (`lacam`).
pub fn expert(setup: &PolicySetup) -> Result<LacamPolicy, BuildError> {
    Ok(LacamPolicy::new(setup)?)
}

/// Builds the policy `kind`.
pub fn build(
    kind: PolicyKind,
    setup: &PolicySetup,
    learned: &Learned,
) -> Result<Box<dyn FleetPolicy>, BuildError> {
    Ok(match kind {
        PolicyKind::Dstar => Box::new(DStarPolicy::new(setup)?),
        PolicyKind::AstarReplan => Box::new(AStarReplanPolicy::new(setup)?),
        PolicyKind::Pibt => Box::new(PibtPolicy::new(setup)?),
        PolicyKind::Lacam => Box::new(LacamPolicy::new(setup)?),
        PolicyKind::Epom | PolicyKind::Chs | PolicyKind::ChsExpert | PolicyKind::ChsPibt => {
            let net = learned.net.clone().ok_or(BuildError::NeedsModel)?;
            let cfg = learned.hybrid;
            match kind {
                PolicyKind::Epom => {
                    Box::new(EpomPolicy::new(setup, net, cfg.obstacles, cfg.sampling)?)
                }
                PolicyKind::ChsExpert | PolicyKind::ChsPibt => {
                    let expert: Box<dyn FleetPolicy> = match kind {
                        PolicyKind::ChsPibt => Box::new(PibtPolicy::new(setup)?),
                        _ => Box::new(LacamPolicy::new(setup)?),
                    };
                    let adviser = Box::new(Expert {
                        policy: expert,
                        actions: Vec::new(),
                        step: None,
                    });
                    // The adviser stands in for the network, so the network's part runs.
                    let cfg = HybridConfig {
                        crowd_policy: CrowdPolicy::Learned,
                        ..cfg
                    };
                    Box::new(Hybrid::new(setup, net, cfg)?.with_adviser(adviser))
                }
                _ => Box::new(Hybrid::new(setup, net, cfg)?),
            }
        }
    })
}
