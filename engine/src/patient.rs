//! Patient profiles (`protocols/patients/*.toml`): who is strapped in. A
//! profile narrows each device's envelope (`[KIND.limits]`) and parameterises
//! the simulated body (`[KIND.body]`, read by the device crate).
//!
//! ```toml
//! name = "stiff knee"
//! description = "post-operative arthrofibrosis, flexion limited to ~60 deg"
//! [knee.limits]
//! angle = [0.0, 75.0]
//! [knee.body]
//! flexion_end_deg = 55.0
//! ```

use std::path::{Path, PathBuf};

/// A loaded patient profile.
#[derive(Debug, Clone)]
pub struct PatientProfile {
    /// Display name.
    pub name: String,
    /// Free-text description.
    pub description: String,
    /// File it was read from (None for the built-in default).
    pub path: Option<PathBuf>,
    /// The profile as parsed, kept whole for the manifest.
    pub table: toml::Table,
}

/// Why a profile could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PatientError {
    /// The file could not be read.
    #[error("cannot read patient profile {path}: {source}")]
    Read {
        /// The path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML does not parse.
    #[error("patient profile {path} is not valid TOML: {message}")]
    Parse {
        /// The path.
        path: String,
        /// Parser message, with line and column.
        message: String,
    },
    /// A field has the wrong type or value.
    #[error("patient profile {path}: {message}")]
    Field {
        /// The path.
        path: String,
        /// What is wrong and what is accepted.
        message: String,
    },
}

impl PatientProfile {
    /// The built-in default patient: an unimpaired adult, every body value at its default.
    pub fn default_patient() -> PatientProfile {
        PatientProfile {
            name: "default (unimpaired adult)".into(),
            description: "built-in default profile".into(),
            path: None,
            table: toml::Table::new(),
        }
    }

    /// Read and parse a profile file.
    pub fn load(path: &Path) -> Result<PatientProfile, PatientError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| PatientError::Read {
            path: p.clone(),
            source,
        })?;
        Self::parse(&text, Some(path.to_path_buf()))
    }

    /// Parse profile text.
    pub fn parse(text: &str, path: Option<PathBuf>) -> Result<PatientProfile, PatientError> {
        let p = path
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "<inline>".into());
        let table: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| PatientError::Parse {
                    path: p.clone(),
                    message: e.to_string(),
                })?;
        let get_str = |k: &str| -> Result<Option<String>, PatientError> {
            match table.get(k) {
                None => Ok(None),
                Some(toml::Value::String(s)) => Ok(Some(s.clone())),
                Some(_) => Err(PatientError::Field {
                    path: p.clone(),
                    message: format!("`{k}` must be a string"),
                }),
            }
        };
        let name = get_str("name")?.unwrap_or_else(|| {
            path.as_ref()
                .and_then(|p| p.file_stem())
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "unnamed".into())
        });
        let description = get_str("description")?.unwrap_or_default();
        Ok(PatientProfile {
            name,
            description,
            path,
            table,
        })
    }

    /// Where the profile came from, for messages.
    pub fn origin(&self) -> String {
        self.path
            .as_ref()
            .map(|p| p.display().to_string())
            .unwrap_or_else(|| "<built-in default>".into())
    }

    /// The `[KIND.SECTION]` table, if present.
    pub fn section(&self, kind: &str, section: &str) -> Option<&toml::Table> {
        self.table.get(kind)?.as_table()?.get(section)?.as_table()
    }

    /// A TOML value as a number (float or integer); `what` names it in the error.
    fn as_number(&self, v: &toml::Value, what: &str) -> Result<f64, PatientError> {
        match v {
            toml::Value::Float(f) => Ok(*f),
            toml::Value::Integer(i) => Ok(*i as f64),
            other => Err(PatientError::Field {
                path: self.origin(),
                message: format!("{what} must be a number, got {}", other.type_str()),
            }),
        }
    }

    /// Read `[KIND.SECTION] key` as a number, with its accepted range.
    pub fn number(
        &self,
        kind: &str,
        section: &str,
        key: &str,
        default: f64,
        range: (f64, f64),
    ) -> Result<f64, PatientError> {
        let Some(v) = self.section(kind, section).and_then(|t| t.get(key)) else {
            return Ok(default);
        };
        let x = self.as_number(v, &format!("[{kind}.{section}] {key}"))?;
        if !(x.is_finite() && x >= range.0 && x <= range.1) {
            return Err(PatientError::Field {
                path: self.origin(),
                message: format!(
                    "[{kind}.{section}] {key} = {x} is out of range: accepts {} to {}",
                    range.0, range.1
                ),
            });
        }
        Ok(x)
    }

    /// Read `[KIND.SECTION] key` as a string.
    pub fn string(
        &self,
        kind: &str,
        section: &str,
        key: &str,
        default: &str,
        accepted: &[&str],
    ) -> Result<String, PatientError> {
        let Some(v) = self.section(kind, section).and_then(|t| t.get(key)) else {
            return Ok(default.to_string());
        };
        match v {
            toml::Value::String(s) if accepted.contains(&s.as_str()) => Ok(s.clone()),
            other => Err(PatientError::Field {
                path: self.origin(),
                message: format!(
                    "[{kind}.{section}] {key} = {other} is not accepted: use one of {}",
                    accepted.join(", ")
                ),
            }),
        }
    }

    /// The `[KIND.limits]` entries as (channel, min, max).
    pub fn limits(&self, kind: &str) -> Result<Vec<(String, f64, f64)>, PatientError> {
        let mut out = Vec::new();
        let Some(t) = self.section(kind, "limits") else {
            return Ok(out);
        };
        for (k, v) in t {
            let pair = v.as_array().and_then(|a| {
                let n = |x: &toml::Value| x.as_float().or_else(|| x.as_integer().map(|i| i as f64));
                match a.as_slice() {
                    [lo, hi] => Some((n(lo)?, n(hi)?)),
                    _ => None,
                }
            });
            let Some((lo, hi)) = pair else {
                return Err(PatientError::Field {
                    path: self.origin(),
                    message: format!("[{kind}.limits] {k} must be [min, max], two numbers"),
                });
            };
            out.push((k.clone(), lo, hi));
        }
        Ok(out)
    }

    /// The `[KIND.params]` entries as (parameter, value): device parameters
    /// that belong to the patient (e.g. body mass for a balance model). The
    /// session checks each name and range against the device kind.
    pub fn params(&self, kind: &str) -> Result<Vec<(String, f64)>, PatientError> {
        let mut out = Vec::new();
        let Some(t) = self.section(kind, "params") else {
            return Ok(out);
        };
        for (k, v) in t {
            let x = self.as_number(v, &format!("[{kind}.params] {k}"))?;
            out.push((k.clone(), x));
        }
        Ok(out)
    }
}
