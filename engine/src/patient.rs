//! Patient profiles (`protocols/patients/*.toml`): who is strapped in. A
//! profile narrows each device's envelope (`[KIND.limits]`) and parameterises
//! the simulated body (`[KIND.body]`, read by the device crate).
//!
//! ```toml
//! id = "p-0042"            # optional: names the patient across sessions (`thera history`)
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

/// A patient id: 1 to 64 ASCII letters, digits, `.`, `_` or `-` (safe in a
/// file name, a command line and a database key).
fn valid_id(id: &str) -> bool {
    (1..=64).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b'-'))
}

/// Why a profile could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PatientError {
    /// The file could not be read.
    #[error("cannot read patient profile {path}")]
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
                    message: toml_error(text, &e),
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
        if let Some(id) = get_str("id")? {
            if !valid_id(&id) {
                return Err(PatientError::Field {
                    path: p.clone(),
                    message: format!(
                        "`id` = {id:?}: a patient id is 1 to 64 letters, digits, `.`, `_` or `-` (it names the patient across sessions)"
                    ),
                });
            }
        }
        Ok(PatientProfile {
            name,
            description,
            path,
            table,
        })
    }

    /// The patient's `id`, which names them across sessions (`thera
    /// history`), if the profile gives one.
    pub fn id(&self) -> Option<&str> {
        self.table.get("id")?.as_str()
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

    /// The `[KIND.SECTION]` table deserialized into `T`, whose unknown
    /// fields are denied (`#[serde(deny_unknown_fields)]`): a misspelled
    /// key is an error that names it and lists the accepted ones. An absent
    /// section gives `T::default()`.
    pub fn section_as<T: serde::de::DeserializeOwned + Default>(
        &self,
        kind: &str,
        section: &str,
    ) -> Result<T, PatientError> {
        let Some(t) = self.section(kind, section) else {
            return Ok(T::default());
        };
        T::deserialize(toml::Value::Table(t.clone())).map_err(|e| PatientError::Field {
            path: self.origin(),
            message: format!("[{kind}.{section}] {}", e.message()),
        })
    }

    /// `value` (the profile's, or `default` when it gives none) checked
    /// against its accepted range; `[KIND.SECTION] key` names it in the error.
    pub fn in_range(
        &self,
        (kind, section, key): (&str, &str, &str),
        value: Option<f64>,
        default: f64,
        range: (f64, f64),
    ) -> Result<f64, PatientError> {
        let x = value.unwrap_or(default);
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

    /// Refuse what the profile says of devices that are not there:
    /// `known` are the device kinds with the profile sections each accepts
    /// besides `limits` and `params`; `used` are the kinds the protocol
    /// uses. An unknown kind, a kind the protocol does not use, an unknown
    /// section, or a section that is not a table is an error naming it and
    /// what is accepted.
    pub fn check_kinds(
        &self,
        known: &[(&str, &[&str])],
        used: &[&str],
    ) -> Result<(), PatientError> {
        let field = |message: String| PatientError::Field {
            path: self.origin(),
            message,
        };
        for (kind, v) in &self.table {
            if kind == "id" || kind == "name" || kind == "description" {
                continue;
            }
            let Some(&(_, sections)) = known.iter().find(|(k, _)| k == kind) else {
                let kinds: Vec<&str> = known.iter().map(|(k, _)| *k).collect();
                return Err(field(format!(
                    "unknown key or device kind `{kind}`: a profile has id, name, description and a table per device kind ({})",
                    kinds.join(", ")
                )));
            };
            if !used.contains(&kind.as_str()) {
                return Err(field(format!(
                    "[{kind}] is for a device kind the protocol does not use (it uses {}): this profile is not for this protocol",
                    used.join(", ")
                )));
            }
            let Some(t) = v.as_table() else {
                return Err(field(format!("`{kind}` must be a table of sections")));
            };
            for (section, sv) in t {
                let accepted: Vec<&str> = ["limits", "params"]
                    .into_iter()
                    .chain(sections.iter().copied())
                    .collect();
                if !accepted.contains(&section.as_str()) {
                    return Err(field(format!(
                        "[{kind}.{section}] is not a section of a {kind} profile: accepted: {}",
                        accepted.join(", ")
                    )));
                }
                if !sv.is_table() {
                    return Err(field(format!("[{kind}.{section}] must be a table")));
                }
            }
        }
        Ok(())
    }

    /// The `[KIND.limits]` entries as (channel, min, max).
    pub fn limits(&self, kind: &str) -> Result<Vec<(String, f64, f64)>, PatientError> {
        self.entries::<[f64; 2]>(kind, "limits", "[min, max], two numbers")
            .map(|v| v.into_iter().map(|(k, [lo, hi])| (k, lo, hi)).collect())
    }

    /// Every entry of `[KIND.SECTION]` deserialized as `T`; a value that is
    /// not one names its key and what is accepted (`expected`).
    fn entries<T: serde::de::DeserializeOwned>(
        &self,
        kind: &str,
        section: &str,
        expected: &str,
    ) -> Result<Vec<(String, T)>, PatientError> {
        let Some(t) = self.section(kind, section) else {
            return Ok(Vec::new());
        };
        t.iter()
            .map(|(k, v)| {
                T::deserialize(v.clone())
                    .map(|x| (k.clone(), x))
                    .map_err(|e| PatientError::Field {
                        path: self.origin(),
                        message: format!(
                            "[{kind}.{section}] {k} must be {expected}: {}",
                            e.message()
                        ),
                    })
            })
            .collect()
    }

    /// The `[KIND.params]` entries as (parameter, value): device parameters
    /// that belong to the patient (e.g. body mass for a balance model). The
    /// session checks each name and range against the device kind.
    pub fn params(&self, kind: &str) -> Result<Vec<(String, f64)>, PatientError> {
        self.entries(kind, "params", "a number")
    }
}

/// A TOML file's parse or type error (a profile's, a rig's, a
/// population's) on one line, as `line L, column C: message`: the parser's
/// own rendering spans several lines (a snippet and a caret), which a
/// terminal-safe message would print as `\x0a` escapes.
pub fn toml_error(text: &str, e: &toml::de::Error) -> String {
    let message = e.message().split_whitespace().collect::<Vec<_>>().join(" ");
    match e.span() {
        Some(span) => {
            let before = text.get(..span.start).unwrap_or(text);
            let line = before.matches('\n').count() + 1;
            let column = before
                .rfind('\n')
                .map_or(before, |i| &before[i + 1..])
                .chars()
                .count()
                + 1;
            format!("line {line}, column {column}: {message}")
        }
        None => message,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_toml_error_is_told_on_one_line_with_its_place() {
        let text = "a = 1\nbus = \n";
        let e = text.parse::<toml::Table>().unwrap_err();
        let told = super::toml_error(text, &e);
        assert!(!told.contains('\n'), "{told}");
        assert!(told.starts_with("line 2, column 7: "), "{told}");
    }
}
