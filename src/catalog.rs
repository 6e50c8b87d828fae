//! The one place that names every fleet policy kind and builds it: the planners' fleets,
//! the learned policy alone and the hybrid. It sits above `fleet`, `learned` and `hybrid`
//! so that none of them has to know the others (the benchmark, the dataset writer and the
//! sessions build their policies here).

use crate::fleet::{
    AStarReplanPolicy, DStarPolicy, FleetError, FleetPolicy, LacamPolicy, PibtPolicy, PolicySetup,
};
use crate::hybrid::{Hybrid, HybridConfig, HybridError};
use crate::learned::{EpomPolicy, PolicyNet};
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
        }
    }

    /// Whether the policy needs the learned model.
    pub fn needs_model(self) -> bool {
        matches!(self, PolicyKind::Epom | PolicyKind::Chs)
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
        PolicyKind::Epom | PolicyKind::Chs => {
            let net = learned.net.clone().ok_or(BuildError::NeedsModel)?;
            let cfg = learned.hybrid;
            if kind == PolicyKind::Epom {
                Box::new(EpomPolicy::new(setup, net, cfg.obstacles, cfg.sampling)?)
            } else {
                Box::new(Hybrid::new(setup, net, cfg)?)
            }
        }
    })
}
