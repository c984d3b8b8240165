//! Checkpoints: a versioned JSON envelope with a SHA-256 checksum of the payload, written
//! atomically (temporary file + rename). Floats round-trip exactly (shortest representation
//! on output, correctly rounded parsing), so a restored state continues bit-identically.
//! Any serialisable payload can be stored: the engine state alone, or a whole run with its
//! servo. Forking is loading (or cloning) one checkpoint many times.

use std::path::Path;

use serde::{Deserialize, Serialize, de::DeserializeOwned};
use serde_json::value::RawValue;
use sha2::{Digest, Sha256};

use crate::error::{SimError, SimResult};

/// Format name in the envelope.
pub const FORMAT: &str = "dem-checkpoint";
/// Current envelope version.
pub const VERSION: u32 = 1;

#[derive(Serialize, Deserialize)]
struct Envelope<'a> {
    format: String,
    version: u32,
    kind: String,
    sha256: String,
    #[serde(borrow)]
    payload: &'a RawValue,
}

/// Lower-case hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// SHA-256 of the canonical serialisation of `value`: two states with equal digests are
/// bit-identical in every serialised field.
pub fn digest<T: Serialize>(value: &T) -> String {
    let bytes = serde_json::to_vec(value).expect("engine types always serialise");
    sha256_hex(&bytes)
}

/// Serialises `payload` of the given `kind` into checkpoint text.
pub fn to_string<T: Serialize>(payload: &T, kind: &str) -> SimResult<String> {
    let body = serde_json::to_string(payload).map_err(|e| SimError::Checkpoint {
        path: "<memory>".into(),
        message: format!("cannot serialise: {e}"),
    })?;
    let raw = RawValue::from_string(body).map_err(|e| SimError::Checkpoint {
        path: "<memory>".into(),
        message: e.to_string(),
    })?;
    let env = Envelope {
        format: FORMAT.into(),
        version: VERSION,
        kind: kind.into(),
        sha256: sha256_hex(raw.get().as_bytes()),
        payload: &raw,
    };
    serde_json::to_string(&env).map_err(|e| SimError::Checkpoint {
        path: "<memory>".into(),
        message: e.to_string(),
    })
}

/// Parses checkpoint text, checking format, version, kind and checksum.
pub fn from_str<T: DeserializeOwned>(text: &str, kind: &str, path: &Path) -> SimResult<T> {
    let err = |message: String| SimError::Checkpoint {
        path: path.to_path_buf(),
        message,
    };
    let env: Envelope =
        serde_json::from_str(text).map_err(|e| err(format!("not a checkpoint envelope: {e}")))?;
    if env.format != FORMAT {
        return Err(err(format!("format `{}`, expected `{FORMAT}`", env.format)));
    }
    if env.version != VERSION {
        return Err(err(format!(
            "version {}, this build reads version {VERSION}",
            env.version
        )));
    }
    if env.kind != kind {
        return Err(err(format!("holds a `{}`, expected a `{kind}`", env.kind)));
    }
    let actual = sha256_hex(env.payload.get().as_bytes());
    if actual != env.sha256 {
        return Err(err(format!(
            "checksum mismatch (stored {}, computed {actual}): the file is corrupt",
            env.sha256
        )));
    }
    serde_json::from_str(env.payload.get())
        .map_err(|e| err(format!("payload does not match the `{kind}` layout: {e}")))
}

/// Writes a checkpoint atomically.
pub fn save<T: Serialize>(path: &Path, payload: &T, kind: &str) -> SimResult<()> {
    let text = to_string(payload, kind)?;
    let io = |context: String| move |source| SimError::Io { context, source };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io(format!("creating {}", dir.display())))?;
    }
    let tmp = path.with_extension("tmp");
    {
        use std::io::Write;
        let mut f =
            std::fs::File::create(&tmp).map_err(io(format!("creating {}", tmp.display())))?;
        f.write_all(text.as_bytes())
            .and_then(|_| f.sync_all())
            .map_err(io(format!("writing {}", tmp.display())))?;
    }
    std::fs::rename(&tmp, path).map_err(io(format!(
        "renaming {} to {}",
        tmp.display(),
        path.display()
    )))
}

/// Reads and verifies a checkpoint.
pub fn load<T: DeserializeOwned>(path: &Path, kind: &str) -> SimResult<T> {
    let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
        context: format!("reading checkpoint {}", path.display()),
        source,
    })?;
    from_str(&text, kind, path)
}
