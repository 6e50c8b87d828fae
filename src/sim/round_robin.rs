//! The League of Robot Runners' 2023 task rule, `roundrobin`: the Start-Kit's
//! `InfAssignSystem::update_tasks` (`src/CompetitionSystem.cpp`, tag `2023-archive`).
//!
//! Robot `k` of `n` gets, as its `c`-th task (from 0), the cell
//! `tasks[(c * n + k) % tasks.len()]`: the task list dealt out like cards and wrapped
//! around, so that the stream never ends. A task is finished when the robot stands on its
//! cell after a move (`BaseSystem::move`), and the next one is assigned in the same
//! timestep; a robot that starts on its first task's cell finishes it only after the first
//! move, and a next task on the cell it stands on only after one more. Each assignment
//! takes the next task id, robots in index order within a timestep. This file is the rule
//! only; [`super::TaskStream::RoundRobin`] plays it in the simulator.

use serde::{Deserialize, Serialize};

/// The `roundrobin` rule's state: the task list and how many tasks each robot got.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RoundRobin {
    tasks: Vec<u32>,
    /// Per robot, the tasks assigned so far (the Start-Kit's `task_counter`).
    counter: Vec<u64>,
}

impl RoundRobin {
    /// The rule for `robots` robots over `tasks` (cell indices, at least one); nothing is
    /// assigned yet.
    pub fn new(tasks: Vec<u32>, robots: usize) -> RoundRobin {
        RoundRobin {
            tasks,
            counter: vec![0; robots],
        }
    }

    /// Robot `k`'s next task, counted as assigned. A robot the rule was not made for (one
    /// added later) or an empty list gets `None`.
    pub fn assign(&mut self, k: usize) -> Option<u32> {
        let n = self.counter.len() as u64;
        let c = self.counter.get_mut(k)?;
        if self.tasks.is_empty() {
            return None;
        }
        let i = (*c * n + k as u64) % self.tasks.len() as u64;
        *c += 1;
        Some(self.tasks[i as usize])
    }

    /// Every robot's first task, counted as assigned (the Start-Kit's first
    /// `update_tasks`, before the first plan).
    pub fn first_tasks(&mut self) -> Vec<u32> {
        (0..self.counter.len())
            .map(|k| {
                self.assign(k)
                    .expect("a robot of the rule, tasks not empty")
            })
            .collect()
    }

    /// The task cells (to check them against a map).
    pub fn cells(&self) -> &[u32] {
        &self.tasks
    }

    /// The number of robots the rule deals to.
    pub fn robots(&self) -> usize {
        self.counter.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tasks_are_dealt_like_cards_and_wrap() {
        let mut r = RoundRobin::new(vec![10, 11, 12, 13, 14], 2);
        assert_eq!(r.first_tasks(), vec![10, 11]);
        // Robot 1 again: c = 1, 1 * 2 + 1 = 3.
        assert_eq!(r.assign(1), Some(13));
        assert_eq!(r.assign(0), Some(12));
        assert_eq!(r.assign(0), Some(14));
        // c = 3 for robot 0: 3 * 2 + 0 = 6, wrapped to 1.
        assert_eq!(r.assign(0), Some(11));
        assert_eq!(r.assign(2), None, "not a robot of the rule");
    }
}
