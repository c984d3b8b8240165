//! Composition mode: the servo law runs inside the simulator's process, as a ROS 2 component
//! container runs several nodes in one process.
//!
//! The lock step over iceoryx2 ([`crate::lockstep`]) costs a round trip per control boundary,
//! and on a loaded machine a wake-up of the servo process as well. A [`ComposedServo`] answers
//! the same [`dem_msgs::ServoInput`] that the simulator would publish, through the same
//! [`crate::lockstep::answer_input`] the servo process uses, and the simulator applies the
//! same fields of the same [`dem_msgs::ServoCommand`]. A composed run is therefore
//! bit-identical to a run with a `dem-servo` process built from the same [`ServoSettings`]
//! (tests compare the two).
//!
//! What a composed run gives up: no servo process to kill, restart or swap at run time
//! (`dem servo swap` needs a separate servo), and no `servo_input` / `servo_command` traffic
//! to watch or record.

use anyhow::{Context, Result, anyhow};
use dem_servo::{Observation, ServoLaw, Targets};

use crate::convert::servo_input;
use crate::lockstep::{BoundaryEvent, SimEnd, answer_input};

/// How a servo law is built: the settings of `dem-servo --law --modulus --relax-time
/// --max-rate`, and of `dem-sim --compose-servo`.
#[derive(Debug, Clone, PartialEq)]
pub struct ServoSettings {
    /// Registry name of the law (`pi`, `parrinello_rahman`).
    pub law: String,
    /// Modulus the gains are tuned for, force/length (> 0).
    pub modulus: f64,
    /// Closed-loop time constant, time unit of the scene (> 0).
    pub relax_time: f64,
    /// Rate cap of stress-controlled components, 1/time (> 0); `None`: the law's default.
    pub max_rate: Option<f64>,
}

impl ServoSettings {
    /// The law, with fresh state. Errors name the setting and its allowed range.
    pub fn build(&self) -> Result<ServoLaw> {
        let mut law =
            ServoLaw::by_name(&self.law, self.modulus, self.relax_time).with_context(|| {
                format!(
                    "servo law `{}` with modulus {} and relax_time {}",
                    self.law, self.modulus, self.relax_time
                )
            })?;
        if let Some(r) = self.max_rate {
            if !(r.is_finite() && r > 0.0) {
                return Err(anyhow!("servo max_rate = {r}: allowed finite and > 0"));
            }
            law.set_max_rate(r);
        }
        Ok(law)
    }
}

/// A servo law answering the simulator's control boundaries in the simulator's own process,
/// with the handover rule of the servo process: the law continues from the echoed state of
/// the last command applied when that command came from a law of its kind, and starts fresh
/// otherwise.
#[derive(Debug, Clone)]
pub struct ComposedServo {
    law: ServoLaw,
    /// Law and law state of the last command applied (the echo of the lock step).
    handover: Option<(String, [f64; 3])>,
    sequence: u64,
    took_over: Option<bool>,
    /// Commands computed so far.
    pub commands: u64,
}

impl ComposedServo {
    /// A composed servo running `law` (its state is replaced at the first boundary when a
    /// handover of the same kind is set, see [`ComposedServo::set_handover`]).
    pub fn new(law: ServoLaw) -> Self {
        ComposedServo {
            law,
            handover: None,
            sequence: 0,
            took_over: None,
            commands: 0,
        }
    }

    /// The law and its current state.
    pub fn law(&self) -> &ServoLaw {
        &self.law
    }

    /// Scales the law's integral term by `factor` in [0, 1] from the next command on (a
    /// probe with `probes.integral_factor` < 1; 1 restores the plain law). A servo process
    /// cannot do this: its gains are its own.
    pub fn set_integral_factor(&mut self, factor: f64) -> Result<()> {
        self.law
            .set_integral_factor(factor)
            .map_err(|e| anyhow!("probes.integral_factor = {factor}: {e}"))
    }

    /// Whether the law took over a handed-over state at its first boundary (`None` before it).
    pub fn took_over(&self) -> Option<bool> {
        self.took_over
    }

    /// Sets the law state echoed to the servo (after loading a checkpoint), as
    /// [`crate::SimEnd::set_handover`] does.
    pub fn set_handover(&mut self, law: &str, state: [f64; 3]) {
        self.handover = Some((law.to_string(), state));
    }

    /// Law and law state of the last command applied.
    pub fn last_law(&self) -> Option<&(String, [f64; 3])> {
        self.handover.as_ref()
    }

    /// The strain rate for the period starting at `obs` (1/time, compression positive):
    /// the servo input the simulator would publish, answered as the servo process answers it.
    pub fn exchange(&mut self, targets: &Targets, obs: &Observation) -> Result<[f64; 3]> {
        self.sequence += 1;
        let handover = self.handover.as_ref().map(|(l, s)| (l.as_str(), *s));
        let input = servo_input(targets, obs, self.sequence, handover)?;
        let cmd = answer_input(&mut self.law, &mut self.took_over, &input)?;
        cmd.validate()
            .map_err(|e| anyhow!("composed servo command for step {}: {e}", obs.step))?;
        self.commands += 1;
        self.handover = Some((cmd.law()?.to_string(), cmd.law_state));
        Ok(cmd.strain_rate)
    }
}

/// Where a simulator's servo commands come from: a servo process over the lock step, or a law
/// composed into the simulator's process. Both answer with the same handover rule.
pub enum ServoLink {
    /// A `dem-servo` process over iceoryx2.
    Bus(Box<SimEnd>),
    /// The law in this process.
    Composed(ComposedServo),
}

impl ServoLink {
    /// The strain rate for the period starting at `obs` (1/time, compression positive).
    pub fn exchange(&mut self, targets: &Targets, obs: &Observation) -> Result<[f64; 3]> {
        match self {
            ServoLink::Bus(end) => end.exchange(targets, obs),
            ServoLink::Composed(servo) => servo.exchange(targets, obs),
        }
    }

    /// Sets the law state echoed to the servo (after loading a checkpoint).
    pub fn set_handover(&mut self, law: &str, state: [f64; 3]) {
        match self {
            ServoLink::Bus(end) => end.set_handover(law, state),
            ServoLink::Composed(servo) => servo.set_handover(law, state),
        }
    }

    /// Law and law state of the last command applied.
    pub fn last_law(&self) -> Option<&(String, [f64; 3])> {
        match self {
            ServoLink::Bus(end) => end.last_law(),
            ServoLink::Composed(servo) => servo.last_law(),
        }
    }

    /// What happened at boundaries (servo lost, attached, law changed); a composed servo has
    /// no such events.
    pub fn events(&self) -> &[BoundaryEvent] {
        match self {
            ServoLink::Bus(end) => &end.log,
            ServoLink::Composed(_) => &[],
        }
    }

    /// Publishes an event through the lock step's event publisher; `false` for a composed
    /// servo, which has none (the caller publishes it).
    pub fn event(
        &mut self,
        severity: dem_msgs::Severity,
        code: u32,
        step: u64,
        time: f64,
        text: &str,
    ) -> bool {
        match self {
            ServoLink::Bus(end) => {
                end.event(severity, code, step, time, text);
                true
            }
            ServoLink::Composed(_) => false,
        }
    }

    /// Whether the law runs in this process.
    pub fn is_composed(&self) -> bool {
        matches!(self, ServoLink::Composed(_))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dem_servo::ComponentMode;

    fn settings(law: &str) -> ServoSettings {
        ServoSettings {
            law: law.into(),
            modulus: 5000.0,
            relax_time: 0.2,
            max_rate: Some(0.005),
        }
    }

    fn obs(step: u64, s22: f64) -> Observation {
        Observation {
            step,
            time: step as f64 * 1e-3,
            stress: [1.0, s22, 0.0],
            period: 1e-2,
        }
    }

    /// The composed servo gives exactly what the same law gives when it is driven directly,
    /// boundary after boundary (the law state carries over through the echo).
    #[test]
    fn matches_the_law_driven_directly() -> Result<()> {
        for name in ["pi", "parrinello_rahman"] {
            let mut direct = settings(name).build()?;
            let mut composed = ComposedServo::new(settings(name).build()?);
            let t = Targets {
                modes: [
                    ComponentMode::Stress(1.0),
                    ComponentMode::Stress(1.2),
                    ComponentMode::Stress(0.0),
                ],
            };
            for k in 0..50u64 {
                let o = obs(10 * k, 1.0 + 0.01 * (k as f64).sin());
                let a = direct.command(&t, &o);
                let b = composed.exchange(&t, &o)?;
                assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "{name} at {k}");
            }
            assert_eq!(composed.commands, 50);
            assert_eq!(composed.took_over(), Some(false));
        }
        Ok(())
    }

    /// With the integral term scaled to 0 the composed law answers exactly as the law driven
    /// directly with the same factor; 1 restores it.
    #[test]
    fn integral_factor_matches_the_law_driven_directly() -> Result<()> {
        let mut direct = settings("pi").build()?;
        let mut composed = ComposedServo::new(settings("pi").build()?);
        direct.set_integral_factor(0.0)?;
        composed.set_integral_factor(0.0)?;
        let t = Targets {
            modes: [ComponentMode::Stress(1.0); 3],
        };
        for k in 0..20u64 {
            let o = obs(10 * k, 0.9 + 0.01 * k as f64);
            let a = direct.command(&t, &o);
            let b = composed.exchange(&t, &o)?;
            assert_eq!(a.map(f64::to_bits), b.map(f64::to_bits), "at {k}");
        }
        let mut pr = ComposedServo::new(settings("parrinello_rahman").build()?);
        let e = format!(
            "{:#}",
            pr.set_integral_factor(0.0).expect_err("no integral term")
        );
        assert!(e.contains("probes.integral_factor"), "{e}");
        Ok(())
    }

    /// A handover of the same kind is taken over, one of another kind is not.
    #[test]
    fn handover_rule() -> Result<()> {
        let t = Targets::default();
        let mut same = ComposedServo::new(settings("pi").build()?);
        same.set_handover("pi", [0.1, 0.2, 0.3]);
        same.exchange(&t, &obs(0, 1.0))?;
        assert_eq!(same.took_over(), Some(true));
        let mut other = ComposedServo::new(settings("pi").build()?);
        other.set_handover("parrinello_rahman", [0.1, 0.2, 0.3]);
        other.exchange(&t, &obs(0, 1.0))?;
        assert_eq!(other.took_over(), Some(false));
        assert_eq!(other.last_law().map(|(l, _)| l.as_str()), Some("pi"));
        Ok(())
    }

    #[test]
    fn bad_settings_name_the_field() {
        let mut s = settings("pi");
        s.max_rate = Some(-1.0);
        let e = format!("{:#}", s.build().expect_err("negative max_rate refused"));
        assert!(e.contains("max_rate"), "{e}");
        let e = format!("{:#}", settings("nope").build().expect_err("unknown law"));
        assert!(e.contains("nope"), "{e}");
    }
}
