//! The one PIBT (Priority Inheritance with Backtracking, Okumura et al. 2022): the
//! recursion that gives each agent, in priority order, the best option nobody reserved,
//! making the agent in that cell inherit the priority and move out of the way, and backing
//! off when it cannot.
//!
//! Written once, parameterised by the two things its users differ in:
//! - where an agent's options come from ([`Options`]): the full-information planner
//!   ([`Pibt`], in `full.rs`) ranks the cells around an agent by true distance tables; the
//!   hybrid's inheritance ranks them by each agent's own plan and knowledge;
//! - how a robot may follow another out of its cell ([`Rules`]): what the executor
//!   carries out (cycles of agents, following behind a lower index, no following at all).
//!
//! Around the recursion, the same escapes from livelocks for both (`escape.rs`): a move the
//! executor refused is retried first at the next step, the stall clock that draws new
//! priorities, and the swap technique's corridor test. The priority order itself is the
//! caller's.

mod escape;
mod full;
mod inheritance;

pub use escape::STALL_STEPS;
pub(crate) use escape::{break_cycles, Corridors};
pub use full::Pibt;
pub use inheritance::{FollowRule, Options, PriorityInheritance, Rules, View};
