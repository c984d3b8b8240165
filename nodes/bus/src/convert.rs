//! Lossless conversion between the engine's control types and the lock-step messages. Every
//! float is copied, never recomputed, so a trajectory over the bus is bit-identical to one in
//! a single process.

use anyhow::{Context, Result, anyhow};
use dem_msgs::{Header, ServoCommand, ServoInput, ServoMode};
use dem_servo::{ComponentMode, Observation, ServoLaw, Targets};

/// Modes and targets of the three components.
pub fn targets_to_wire(t: &Targets) -> ([ServoMode; 3], [f64; 3]) {
    let mut modes = [ServoMode::StrainRate; 3];
    let mut values = [0.0; 3];
    for (k, m) in t.modes.iter().enumerate() {
        (modes[k], values[k]) = match *m {
            ComponentMode::StrainRate(v) => (ServoMode::StrainRate, v),
            ComponentMode::Stress(v) => (ServoMode::Stress, v),
        };
    }
    (modes, values)
}

/// Targets from modes and values.
pub fn targets_from_wire(modes: [ServoMode; 3], values: [f64; 3]) -> Targets {
    let mut t = Targets::default();
    for k in 0..3 {
        t.modes[k] = match modes[k] {
            ServoMode::StrainRate => ComponentMode::StrainRate(values[k]),
            ServoMode::Stress => ComponentMode::Stress(values[k]),
        };
    }
    t
}

/// The servo input of a control boundary.
pub fn servo_input(
    targets: &Targets,
    obs: &Observation,
    sequence: u64,
    handover: Option<(&str, [f64; 3])>,
) -> Result<ServoInput> {
    let (modes, values) = targets_to_wire(targets);
    let mut input = ServoInput {
        header: Header::now(obs.step, obs.time),
        period: obs.period,
        stress: obs.stress,
        targets: values,
        sequence,
        ..Default::default()
    };
    input.set_modes(modes);
    if let Some((law, state)) = handover {
        input.set_handover(law, state)?;
    }
    input.validate()?;
    Ok(input)
}

/// The observation and targets a servo input carries.
pub fn observation_of(input: &ServoInput) -> Result<(Targets, Observation)> {
    input.validate()?;
    let targets = targets_from_wire(input.modes()?, input.targets);
    Ok((
        targets,
        Observation {
            step: input.header.step,
            time: input.header.time,
            stress: input.stress,
            period: input.period,
        },
    ))
}

/// The command a law gives for an input.
pub fn command_for(law: &mut ServoLaw, input: &ServoInput) -> Result<ServoCommand> {
    let (targets, obs) = observation_of(input)?;
    let rate = law.command(&targets, &obs);
    let mut cmd = ServoCommand {
        header: Header::now(input.header.step, input.header.time),
        sequence: input.sequence,
        targets: input.targets,
        law_state: law.state(),
        ..Default::default()
    };
    cmd.set_law(law.name())?;
    cmd.set_modes(input.modes()?);
    cmd.set_strain_rate(rate);
    cmd.validate()
        .map_err(|e| anyhow!("the law produced an invalid command: {e}"))?;
    Ok(cmd)
}

/// Targets from the command-line form `mode:value,mode:value,mode:value` (components 11, 22,
/// 12; mode `stress` (force/length) or `rate` (strain rate, 1/time), compression positive).
/// Errors name the entry and the allowed forms.
pub fn parse_targets(text: &str) -> Result<Targets> {
    let parts: Vec<&str> = text.split(',').collect();
    if parts.len() != 3 {
        anyhow::bail!("--targets `{text}`: needs three `mode:value` entries (11, 22, 12)");
    }
    let mut t = Targets::default();
    for (k, p) in parts.iter().enumerate() {
        let (mode, value) = p.split_once(':').with_context(|| {
            format!("--targets entry `{p}`: expected `stress:VALUE` or `rate:VALUE`")
        })?;
        let v: f64 = value
            .parse()
            .with_context(|| format!("--targets entry `{p}`: `{value}` is not a number"))?;
        if !v.is_finite() {
            anyhow::bail!("--targets entry `{p}`: value must be finite");
        }
        t.modes[k] = match mode {
            "stress" => ComponentMode::Stress(v),
            "rate" => ComponentMode::StrainRate(v),
            other => {
                anyhow::bail!("--targets entry `{p}`: mode `{other}`, allowed `stress` or `rate`")
            }
        };
    }
    Ok(t)
}
