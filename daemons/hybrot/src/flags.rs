//! Flag values several verbs share: a positive finite number of seconds, and
//! where a named configuration file is found.

use std::path::{Path, PathBuf};

/// A number of seconds or milliseconds: finite and > 0 (`nan`, `inf` and negative
/// values would otherwise reach `Duration::from_secs_f64`, which panics on them).
pub fn positive_finite(text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("expected a number, found {text:?}"))?;
    if v.is_finite() && v > 0.0 && v <= 1e9 {
        Ok(v)
    } else {
        Err(format!(
            "expected a finite number > 0 (and at most 1e9), found {text}"
        ))
    }
}

/// The configuration to use: the one given, else `config/<name>` in the
/// working directory, else the one shipped beside the build.
pub fn resolve_config(given: Option<PathBuf>, name: &str) -> anyhow::Result<PathBuf> {
    if let Some(p) = given {
        return Ok(p);
    }
    let local = Path::new("config").join(name);
    if local.exists() {
        return Ok(local);
    }
    let exe = std::env::current_exe()?;
    // target/<profile>/hybrot -> <workspace>/config/<name>
    if let Some(ws) = exe.parent().and_then(Path::parent).and_then(Path::parent) {
        let shipped = ws.join("config").join(name);
        if shipped.exists() {
            return Ok(shipped);
        }
    }
    anyhow::bail!("config/{name} not found; pass --config FILE")
}
