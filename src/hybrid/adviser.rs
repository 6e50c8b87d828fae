//! An adviser that decides for the agents in policy mode in place of the network. It
//! exists to measure what the network could buy at best (issue 15): with a
//! full-information expert as the adviser (`chs bench --policy chs-expert`), the hybrid
//! runs as it would with a network that imitated that expert perfectly. It is a research
//! instrument of the benchmark, never of a session: an expert needs the true map.

use crate::grid::Action;
use crate::learned::ActionProbs;
use crate::sim::FleetObs;

/// A move for every agent of `obs`; the hybrid reads them only for the agents it would
/// have run through the network.
pub trait Adviser: Send {
    fn advise(&mut self, obs: &FleetObs) -> &[Action];
}

/// The probabilities that stand for the adviser's move `a` where the network's would
/// be: nearly all of the mass on `a`, and a little on every other move, so that the
/// ranking still orders them and none is ruled out.
pub(super) fn advice_probs(a: Action) -> ActionProbs {
    let mut p = [1e-3f32; 5];
    p[a.index() as usize] = 1.0 - 4e-3;
    p
}
