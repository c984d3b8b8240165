//! Scene files (TOML) for the in-process laboratory: which family, how many disks, which seed,
//! and any override of the preparation and biaxial settings. Unknown keys are rejected.
//!
//! ```toml
//! name = "small-a4"        # run name: output goes to <output>/<name>
//! family = "A4"            # A3 A4 A5 B3 B4 B5 (paper Table 1)
//! particles = 400
//! seed = 1
//! [preparation]            # any field of PreparationSpec, e.g.
//! time_step = { c = 0.15, allow_unstable = false }
//! [biaxial]                # any field of BiaxialSpec
//! max_axial_strain = 0.01
//! ```

use serde::{Deserialize, Serialize};

use crate::error::{SimError, SimResult};
use crate::programme::{BiaxialSpec, Family, PreparationSpec};

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    name: String,
    family: String,
    particles: usize,
    #[serde(default = "default_seed")]
    seed: u64,
    #[serde(default)]
    preparation: Option<toml::Table>,
    #[serde(default)]
    biaxial: Option<toml::Table>,
}

fn default_seed() -> u64 {
    1
}

/// A fully resolved scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// Run name (a valid file name and ROS 2 name token: letters, digits, `_`, `-`).
    pub name: String,
    /// Family preset the settings started from.
    pub family: Family,
    /// Preparation settings after overrides.
    pub preparation: PreparationSpec,
    /// Biaxial settings after overrides.
    pub biaxial: BiaxialSpec,
}

fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

fn overridden<T: Serialize + serde::de::DeserializeOwned + Clone>(
    base: &T,
    over: Option<&toml::Table>,
    section: &str,
) -> SimResult<T> {
    let Some(over) = over else {
        return Ok(base.clone());
    };
    let mut table = toml::Table::try_from(base)
        .map_err(|e| SimError::invalid(section, "defaults", e.to_string()))?;
    merge(&mut table, over);
    toml::Value::Table(table)
        .try_into()
        .map_err(|e| SimError::invalid(format!("[{section}]"), "override", e.to_string()))
}

impl Scene {
    /// Parses scene text (`origin` names the file in errors).
    pub fn parse(text: &str, origin: &str) -> SimResult<Self> {
        let file: SceneFile = toml::from_str(text)
            .map_err(|e| SimError::invalid(origin, "scene file", e.to_string()))?;
        if file.name.is_empty()
            || !file
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(SimError::invalid(
                "name",
                &file.name,
                "non-empty, letters, digits, `_` and `-` only",
            ));
        }
        let family = Family::parse(&file.family)?;
        let mut prep = PreparationSpec::family(family, file.particles, file.seed);
        prep = overridden(&prep, file.preparation.as_ref(), "preparation")?;
        let biaxial = overridden(&BiaxialSpec::default(), file.biaxial.as_ref(), "biaxial")?;
        prep.gas.validate()?;
        Ok(Scene {
            name: file.name,
            family,
            preparation: prep,
            biaxial,
        })
    }

    /// Reads a scene file.
    pub fn read(path: &std::path::Path) -> SimResult<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            context: format!("reading scene {}", path.display()),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }
}
