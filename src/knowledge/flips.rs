//! The common map's flip log: the cells whose passability flipped in the shared map, in
//! order, and how far each agent's planner has read them.
//!
//! Where every agent plans on the one shared map (`FleetKnowledge`'s common map), a flip
//! is written once here instead of into every agent's change list; each planner takes what
//! it has not read yet when it plans. What every agent has read is dropped; past a limit,
//! agents that fell behind by more than half of it (ones that do not plan: arrived, held)
//! lose what they had not read and are told so, so that their planners start over.

/// The log and the agents' cursors into it (absolute positions: `base` is the position of
/// the first flip still held).
#[derive(Clone, Debug, Default)]
pub(super) struct FlipLog {
    flips: Vec<u32>,
    base: usize,
    cursors: Vec<usize>,
    lost: Vec<bool>,
}

impl FlipLog {
    /// How many flips were ever written (it only grows: dropping read flips moves `base`).
    pub(super) fn end(&self) -> usize {
        self.base + self.flips.len()
    }

    /// Cursors for `agents` agents; the ones added start at the end.
    pub fn grow(&mut self, agents: usize) {
        let end = self.end();
        self.cursors.resize(agents, end);
        self.lost.resize(agents, false);
    }

    /// Every one of `agents` agents at the end, nothing lost (knowledge just restored:
    /// planners are rebuilt anyway).
    pub fn reset(&mut self, agents: usize) {
        self.cursors.clear();
        self.lost.clear();
        self.grow(agents);
    }

    /// The flips written since position `from` (an earlier [`FlipLog::end`]), or `None`
    /// when some of them were dropped already.
    pub(super) fn since(&self, from: usize) -> Option<&[u32]> {
        let k = from.checked_sub(self.base)?;
        self.flips.get(k..)
    }

    pub fn push(&mut self, cell: u32) {
        self.flips.push(cell);
    }

    /// Appends to `out` what agent `i` has not read yet, and moves its cursor to the end.
    pub fn take(&mut self, i: usize, out: &mut Vec<u32>) {
        let end = self.end();
        if let Some(c) = self.cursors.get_mut(i) {
            let from = (*c).max(self.base) - self.base;
            out.extend_from_slice(&self.flips[from..]);
            *c = end;
        }
    }

    /// Whether agent `i` lost flips it had not read; asking clears it.
    pub fn take_lost(&mut self, i: usize) -> bool {
        self.lost.get_mut(i).is_some_and(std::mem::take)
    }

    /// Drops what every agent has read; past `limit` flips held, agents behind by more
    /// than half of it lose theirs first.
    pub fn compact(&mut self, limit: usize) {
        let end = self.end();
        if self.flips.len() > limit {
            let keep_from = end - limit / 2;
            for (c, lost) in self.cursors.iter_mut().zip(&mut self.lost) {
                if *c < keep_from {
                    *c = end;
                    *lost = true;
                }
            }
        }
        let upto = self
            .cursors
            .iter()
            .copied()
            .min()
            .unwrap_or(end)
            .max(self.base);
        self.flips.drain(..upto - self.base);
        self.base = upto;
    }

    pub fn bytes(&self) -> usize {
        self.flips.capacity() * 4
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn readers_take_what_they_missed_and_laggards_lose_it_past_the_limit() {
        let mut log = FlipLog::default();
        log.grow(2);
        (0..6).for_each(|c| log.push(c));
        let mut out = Vec::new();
        log.take(0, &mut out);
        assert_eq!(out, [0, 1, 2, 3, 4, 5]);
        // Agent 1 has read nothing: nothing can go.
        log.compact(100);
        assert_eq!(log.flips.len(), 6);
        (6..12).for_each(|c| log.push(c));
        out.clear();
        log.take(0, &mut out);
        assert_eq!(out, [6, 7, 8, 9, 10, 11]);
        // Past the limit (8): agent 1, 12 behind, loses them; everything read goes.
        log.compact(8);
        assert!(log.take_lost(1) && !log.take_lost(1), "told once");
        assert!(!log.take_lost(0));
        assert!(log.flips.is_empty() && log.base == 12);
        out.clear();
        log.take(1, &mut out);
        assert!(out.is_empty());
        // A newcomer starts at the end.
        log.push(12);
        log.grow(3);
        log.take(2, &mut out);
        assert!(out.is_empty());
        log.take(1, &mut out);
        assert_eq!(out, [12]);
    }
}
