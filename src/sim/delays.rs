//! Robots that fail to move: the simulator's model of a real fleet's delays (a late start,
//! a blocked sensor, an e-stop), so that a planner's joint actions can be tried against
//! them (`chs bench --delay P --freeze K`). Drawn from a stream of its own, so that adding
//! delays changes nothing else of an episode (goals drawn in `restart` mode stay the same).

use super::error::SimError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// How long a frozen robot stands still.
pub const FREEZE_STEPS: u32 = 20;

/// Which robots fail to move at each step.
#[derive(Clone, Debug)]
pub struct Delays {
    p: f64,
    /// `(agent, first step, last step)` of each freeze.
    freezes: Vec<(usize, u32, u32)>,
    rng: ChaCha8Rng,
    failed: Vec<bool>,
}

impl Delays {
    /// Each step, every robot fails to move with probability `p`; besides, `freeze`
    /// distinct robots (of `agents`) each stand still for [`FREEZE_STEPS`] steps from a
    /// step drawn uniformly in an episode of `max_steps`.
    pub fn new(
        p: f64,
        freeze: usize,
        agents: usize,
        max_steps: u32,
        seed: u64,
    ) -> Result<Self, SimError> {
        if !(0.0..1.0).contains(&p) {
            return Err(SimError::DelayOutOfRange(p));
        }
        if freeze > agents {
            return Err(SimError::TooManyFrozen { freeze, agents });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x00de_1a75);
        let mut robots: Vec<usize> = (0..agents).collect();
        let mut freezes = Vec::with_capacity(freeze);
        for k in 0..freeze {
            let j = rng.random_range(k..agents);
            robots.swap(k, j);
            let last_start = max_steps.saturating_sub(FREEZE_STEPS).max(1);
            let from = rng.random_range(0..last_start);
            freezes.push((robots[k], from, from + FREEZE_STEPS - 1));
        }
        Ok(Delays {
            p,
            freezes,
            rng,
            failed: Vec::new(),
        })
    }

    /// Whether the model makes anyone fail (for a caller that can skip the draw).
    pub fn is_none(&self) -> bool {
        self.p == 0.0 && self.freezes.is_empty()
    }

    /// The robots (of `agents`) that fail to move at step `step`.
    pub fn draw(&mut self, step: u32, agents: usize) -> &[bool] {
        self.failed.clear();
        self.failed.resize(agents, false);
        if self.p > 0.0 {
            for f in self.failed.iter_mut() {
                *f = self.rng.random::<f64>() < self.p;
            }
        }
        for &(a, from, to) in &self.freezes {
            if a < agents && (from..=to).contains(&step) {
                self.failed[a] = true;
            }
        }
        &self.failed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fails_about_p_of_the_moves() {
        let mut d = Delays::new(0.3, 0, 100, 320, 7).unwrap();
        let failed: usize = (0..100)
            .map(|t| d.draw(t, 100).iter().filter(|&&f| f).count())
            .sum();
        assert!((2_700..3_300).contains(&failed), "{failed} of 10000");
    }

    #[test]
    fn freezes_k_distinct_robots_for_20_steps() {
        let mut d = Delays::new(0.0, 4, 64, 320, 3).unwrap();
        let mut frozen_steps = vec![0; 64];
        for t in 0..320 {
            for (a, &f) in d.draw(t, 64).iter().enumerate() {
                frozen_steps[a] += f as u32;
            }
        }
        assert_eq!(frozen_steps.iter().filter(|&&s| s > 0).count(), 4);
        assert!(frozen_steps.iter().all(|&s| s == 0 || s == FREEZE_STEPS));
    }

    #[test]
    fn refuses_what_cannot_be() {
        assert_eq!(
            Delays::new(1.0, 0, 4, 10, 0).unwrap_err(),
            SimError::DelayOutOfRange(1.0)
        );
        let err = Delays::new(0.1, 5, 4, 10, 0).unwrap_err();
        assert_eq!(err.to_string(), "cannot freeze 5 robots of 4");
        assert!(Delays::new(0.0, 0, 4, 10, 0).unwrap().is_none());
    }
}
