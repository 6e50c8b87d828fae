//! Fleet policies behind one trait: what the hybrid controller, `chs bench` and the
//! service call once per step to turn the fleet's observations into a joint action.
//!
//! - [`DStarPolicy`] (`dstar`): incremental D* Lite per agent on its knowledge; waits when
//!   the next cell holds a visible agent. [`DStarFleet`] is also the D* Lite half of the
//!   hybrid.
//! - [`AStarReplanPolicy`] (`astar-replan`): A* from scratch per agent per step, which is
//!   what the CHS authors' Python code does in effect (their D* Lite is reset before every
//!   call).
//! - [`PibtPolicy`] (`pibt`): full-information centralised PIBT, collision-free by
//!   construction: the quality reference and the expert the learned policy imitates.
//! - [`LacamPolicy`] (`lacam`): full-information LaCAM, executed one configuration a step.
//!
//! Which kinds exist and how each is built (the learned ones included) is the business of
//! the catalog, a layer above this one; this layer knows nothing of the learned policy.

mod astar_replan_policy;
mod dstar_policy;
mod fallbacks;
mod lacam_policy;
mod moves;
mod pibt_policy;
mod policy;

pub use astar_replan_policy::AStarReplanPolicy;
pub use dstar_policy::{DStarFleet, DStarPolicy};
pub use fallbacks::{Fallbacks, StallStats};
pub use lacam_policy::LacamPolicy;
pub use pibt_policy::PibtPolicy;
pub use policy::{FleetError, FleetPolicy, PolicySetup, PolicyStats};
