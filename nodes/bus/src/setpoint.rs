//! Set-point changes while running: [`dem_msgs::SetpointCommand`]s on `/dem/<run>/setpoint`
//! give the stage a simulator runs new targets at a named control boundary.
//!
//! The simulator reads the topic at every control boundary, before the boundary's servo
//! exchange. A command is checked like the targets of a local `run_stage` job (finite values,
//! valid modes); it waits until its boundary `at_step` (0: the next one; a step between two
//! boundaries: the first boundary after it) and is then applied, the step recorded. It is
//! refused when its boundary has passed, or when the stage does not take set-points (a
//! probe, a preparation, a hold point or a biaxial stage follows its own protocol). The same
//! commands at the same steps give the same trajectory, composed or over the lock step.

use anyhow::{Context, Result};
use dem_msgs::SetpointCommand;
use dem_servo::Targets;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::convert::targets_from_wire;
use crate::ports::{self, Svc};

/// What became of one set-point command.
#[derive(Debug, Clone, PartialEq)]
pub enum SetpointAnswer {
    /// Applied at the boundary `step`: the stage's targets are now `targets`.
    Applied {
        /// The sender's sequence number.
        sequence: u64,
        /// The boundary (engine step) from which the targets hold.
        step: u64,
        /// The new targets.
        targets: Targets,
    },
    /// Refused, with the reason.
    Refused {
        /// The sender's sequence number (0 if the command could not be read).
        sequence: u64,
        /// Why.
        reason: String,
    },
}

/// The simulator's set-point inbox.
pub struct Setpoints {
    sub: Subscriber<Svc, SetpointCommand, ()>,
    /// Accepted commands waiting for their boundary, in arrival order.
    pending: Vec<SetpointCommand>,
    /// Every answer so far (applied and refused), in order.
    pub log: Vec<SetpointAnswer>,
}

impl Setpoints {
    /// Subscribes to `/dem/<run>/setpoint` on `node`.
    pub fn new(node: &Node<Svc>, run: &str) -> Result<Self> {
        let sub = ports::pubsub::<SetpointCommand>(node, run, dem_msgs::topics::SETPOINT)?
            .subscriber_builder()
            .buffer_size(ports::BUFFER)
            .create()
            .context("subscribing to the setpoint topic")?;
        Ok(Setpoints {
            sub,
            pending: Vec::new(),
            log: Vec::new(),
        })
    }

    /// At the control boundary `step`: reads new commands, refuses those that are invalid,
    /// late, or (with `accepting` false) sent to a stage that takes none, and applies to
    /// `targets` every pending command whose boundary has come, in arrival order. Returns the
    /// answers of this boundary (also kept in [`Setpoints::log`]).
    pub fn at_boundary(
        &mut self,
        step: u64,
        accepting: bool,
        stage: &str,
        targets: &mut Targets,
    ) -> Result<Vec<SetpointAnswer>> {
        let mut answers = Vec::new();
        while let Some(sample) = self.sub.receive().context("receiving set-points")? {
            let cmd = *sample;
            drop(sample);
            if let Err(e) = cmd.validate() {
                answers.push(SetpointAnswer::Refused {
                    sequence: cmd.sequence,
                    reason: format!("invalid: {e}"),
                });
                continue;
            }
            if !accepting {
                answers.push(SetpointAnswer::Refused {
                    sequence: cmd.sequence,
                    reason: format!(
                        "the running {stage} follows its own protocol and takes no set-points \
                         (only a one-stage run or a run_stage job does)"
                    ),
                });
                continue;
            }
            if cmd.at_step != 0 && cmd.at_step < step {
                answers.push(SetpointAnswer::Refused {
                    sequence: cmd.sequence,
                    reason: format!(
                        "too late: boundary {} has passed (the simulator is at step {step})",
                        cmd.at_step
                    ),
                });
                continue;
            }
            self.pending.push(cmd);
        }
        let (due, later): (Vec<_>, Vec<_>) = self
            .pending
            .drain(..)
            .partition(|c| c.at_step == 0 || c.at_step <= step);
        self.pending = later;
        for cmd in due {
            let new = targets_from_wire(cmd.modes()?, cmd.targets);
            *targets = new;
            answers.push(SetpointAnswer::Applied {
                sequence: cmd.sequence,
                step,
                targets: new,
            });
        }
        self.log.extend(answers.iter().cloned());
        Ok(answers)
    }

    /// Refuses every pending command (the stage that would have applied them ended).
    pub fn drop_pending(&mut self, why: &str) -> Vec<SetpointAnswer> {
        let answers: Vec<SetpointAnswer> = self
            .pending
            .drain(..)
            .map(|c| SetpointAnswer::Refused {
                sequence: c.sequence,
                reason: format!("not applied: {why} before boundary {}", c.at_step),
            })
            .collect();
        self.log.extend(answers.iter().cloned());
        answers
    }
}
