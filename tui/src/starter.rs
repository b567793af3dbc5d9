//! `thera new KIND FILE`: a starter protocol for a device kind — its
//! description, parameters with ranges and units, narrowed limits, phases,
//! and comments that explain each line. Each starter passes `thera check`
//! and dry-runs clean with every shipped patient of its kind (tested).

use std::io::Write as _;
use std::path::Path;

use anyhow::{bail, Context, Result};

/// The starters, by device kind.
pub const STARTERS: &[(&str, &str)] = &[
    ("knee", include_str!("starters/knee.rhai")),
    ("balance", include_str!("starters/balance.rhai")),
    ("moonwalker", include_str!("starters/moonwalker.rhai")),
    ("ankle", include_str!("starters/ankle.rhai")),
];

/// The starter of `kind`.
pub fn starter(kind: &str) -> Option<&'static str> {
    STARTERS.iter().find(|(k, _)| *k == kind).map(|(_, s)| *s)
}

/// Write the starter of `kind` to `file`, which must not exist: nothing is
/// ever overwritten.
pub fn write(kind: &str, file: &Path) -> Result<()> {
    let Some(text) = starter(kind) else {
        bail!(
            "unknown device kind `{kind}`; starters: {}",
            STARTERS
                .iter()
                .map(|(k, _)| *k)
                .collect::<Vec<_>>()
                .join(", ")
        );
    };
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(file)
        .with_context(|| {
            if file.exists() {
                format!(
                    "{} exists: thera new never overwrites a file; choose another name",
                    file.display()
                )
            } else {
                format!("cannot create {}", file.display())
            }
        })?;
    f.write_all(text.as_bytes())
        .and_then(|()| f.sync_all())
        .with_context(|| format!("cannot write {}", file.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_device_kind_has_a_starter() {
        for (k, _, _) in thera_devices::DEVICES {
            let kind = k.spec().kind;
            let s = starter(kind).unwrap_or_else(|| panic!("no starter for {kind}"));
            assert!(s.starts_with("//! Starter:"), "{kind}");
            assert!(s.contains(&format!("device(\"{kind}\")")), "{kind}");
        }
        assert_eq!(STARTERS.len(), thera_devices::DEVICES.len());
    }
}
