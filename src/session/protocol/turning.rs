//! Robots that turn in a session (`config.motion: rotate`): each agent's heading, the
//! commands a step answers with, and their checks.
//!
//! The hybrid plans the next cell of every robot ranking the moves along its heading
//! first; [`crate::motion::realize`] then makes the joint move the robots' commands (a
//! robot that must turn first turns and stays, and whoever was queued behind it waits).
//! The session keeps the headings: a simulated world's as its robots turn, an external
//! one's as its reports say (a report without a heading: where the last answer turned it).
//! The log records the commands (LoRR's indices), so that a replay turns the robots again.

use super::error::{Result, SessionError};
use super::session::Session;
use crate::fleet::FleetPolicy;
use crate::grid::Action;
use crate::hybrid::Decision;
use crate::motion::{self, Command, Heading};
use chs_api as api;

/// The engine's heading of a wire heading.
pub(super) fn heading_of(h: api::Heading) -> Heading {
    match h {
        api::Heading::N => Heading::North,
        api::Heading::E => Heading::East,
        api::Heading::S => Heading::South,
        api::Heading::W => Heading::West,
    }
}

/// The wire heading of an engine heading.
pub(super) fn wire_heading(h: Heading) -> api::Heading {
    match h {
        Heading::North => api::Heading::N,
        Heading::East => api::Heading::E,
        Heading::South => api::Heading::S,
        Heading::West => api::Heading::W,
    }
}

/// The first headings of the named agents under `motion`: each spec's (absent: north);
/// none under grid motion, where a spec with a heading is refused.
pub(super) fn first_headings(
    motion: api::Motion,
    specs: &[api::AgentSpec],
) -> Result<Vec<Heading>> {
    if motion == api::Motion::Grid {
        if let Some(k) = specs.iter().position(|s| s.heading.is_some()) {
            return Err(SessionError::field(
                format!("agents[{k}].heading"),
                "a heading needs config.motion \"rotate\" (robots that turn); under \
                 \"grid\" robots have none: leave it out",
            ));
        }
        return Ok(Vec::new());
    }
    Ok(specs
        .iter()
        .map(|s| s.heading.map_or(Heading::North, heading_of))
        .collect())
}

impl Session {
    /// Whether the robots turn (`config.motion: rotate`).
    pub(super) fn rotating(&self) -> bool {
        self.config.motion == api::Motion::Rotate
    }

    /// Refuses headings in the reports of a session whose robots do not turn.
    pub(super) fn check_report_headings(&self, reports: &[api::AgentReport]) -> Result<()> {
        match reports.iter().position(|a| a.heading.is_some()) {
            Some(k) if !self.rotating() => Err(SessionError::agent(
                format!("agents[{k}].heading"),
                &reports[k].id,
                "a heading needs config.motion \"rotate\"; this session's robots do not \
                 turn: leave it out",
            )),
            _ => Ok(()),
        }
    }

    /// The commands of a logged step (LoRR's indices), when the robots turn.
    pub(super) fn logged_commands(&self, seq: u64, logged: &[u8]) -> Result<Vec<Command>> {
        logged
            .iter()
            .map(|&a| match a {
                0 => Ok(Command::Forward),
                1 => Ok(Command::TurnCw),
                2 => Ok(Command::TurnCcw),
                3 => Ok(Command::Wait),
                _ => Err(SessionError::Internal(format!(
                    "logged seq {seq}: command index {a} (0 to 3)"
                ))),
            })
            .collect()
    }

    /// Under rotation, this step's commands: planned (`logged` `None`: the joint move in
    /// `actions` made commands) or logged; `actions` and the decisions become the moves the
    /// robots make. Nothing under grid motion.
    pub(super) fn turn(
        &mut self,
        logged: Option<Vec<Command>>,
        actions: &mut [Action],
        decided: &mut [Decision],
    ) {
        if !self.rotating() {
            return;
        }
        self.headings.resize(actions.len(), Heading::North);
        let commands = match logged {
            Some(c) => {
                for (i, a) in actions.iter_mut().enumerate() {
                    *a = c[i].movement(self.headings[i]);
                }
                c
            }
            None => motion::realize(
                self.world.dims(),
                &self.obs.positions,
                &self.obs.active,
                &self.headings,
                actions,
                FleetPolicy::wanted(&self.hybrid),
            ),
        };
        for (d, &a) in decided.iter_mut().zip(actions.iter()) {
            d.action = a;
        }
        motion::turn(&mut self.headings, &commands, &[]);
        self.commands = commands;
    }

    /// Agent `i`'s wire heading now (`None` when the robots do not turn).
    pub(super) fn heading(&self, i: usize) -> Option<api::Heading> {
        self.headings.get(i).map(|&h| wire_heading(h))
    }

    /// Agent `i`'s answered action as `(index, name)`: its command when the robots turn.
    pub(super) fn answered(&self, i: usize, d: &Decision) -> (u8, &'static str) {
        match self.commands.get(i) {
            Some(c) if self.rotating() => (c.index(), c.name()),
            _ => (d.action.index(), d.action.name()),
        }
    }
}
