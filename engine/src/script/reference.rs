//! The script API read off its own registration, for authors and their
//! editors: Rhai definition files (`.d.rhai`, for the Rhai language
//! server's completion and hover) and the same reference as Markdown
//! (`thera api --markdown`, kept in the repository as `docs/api.md`).
//!
//! Both come from an engine built exactly as a session builds one
//! ([`build_engine`]) on a host that runs no session: the names, parameter
//! names and types and documentation are those the registration gives
//! (rhai's `metadata`), so neither can drift from what a protocol runs
//! against.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::rc::Rc;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use rhai::Engine;
use serde_json::Value;

use super::{build_engine, Backend, ControlLost, ExternalStop, Host, ScriptLimits};
use crate::control::{Command, Snapshot};
use crate::device::DeviceKind;
use crate::supervisor::StopCause;

/// A backend of no session: an engine built on it only describes the API.
struct Idle;

impl Backend for Idle {
    fn send(&mut self, _seq: u64, _cmd: Command) {}

    fn step(&mut self, _period: f64, _out: &mut Snapshot) -> Result<(), ControlLost> {
        Err(ControlLost(
            "no session: this engine only describes the script API".into(),
        ))
    }

    fn refresh(&mut self) -> Snapshot {
        Snapshot::idle()
    }
}

/// The script API's engine for `kinds`, as a session registers it, on a
/// host that runs no session.
pub fn api_engine(kinds: &[&'static dyn DeviceKind]) -> Engine {
    let host = Host::new(
        Idle,
        Vec::new(),
        0.01,
        ExternalStop {
            flag: Arc::new(AtomicBool::new(false)),
            cause: Arc::new(|| StopCause::Operator),
        },
        BTreeMap::new(),
        ScriptLimits::default(),
    );
    build_engine(Rc::new(RefCell::new(host)), kinds)
}

/// The definition files of the API: (file name, text), as the Rhai
/// language server reads them from a directory — Rhai's own built-in
/// functions and operators (its hand-written files), and the static module
/// with Thera's API. The functions of Rhai's standard packages (`min`,
/// `max`, string and array methods) are left out: Rhai writes some of their
/// types in forms of its own that its definition grammar does not have
/// (`range: range=`, a missing return type), and the language server knows
/// its standard library already.
pub fn definitions(kinds: &[&'static dyn DeviceKind]) -> Vec<(String, String)> {
    let engine = api_engine(kinds);
    let defs = engine.definitions().include_standard_packages(false);
    let mut files = vec![
        (
            "__builtin__.d.rhai".to_string(),
            format!("module static;\n\n{}", defs.builtin_functions()),
        ),
        (
            "__builtin-operators__.d.rhai".to_string(),
            format!("module static;\n\n{}", defs.builtin_functions_operators()),
        ),
    ];
    files.extend(defs.iter_files());
    files
}

/// One function of the API as registered.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiFn {
    /// Its name (`move_to`; a property's without `get$`/`set$`).
    pub name: String,
    /// `get` or `set` for a property's getter or setter, else empty.
    pub accessor: &'static str,
    /// Its parameters as `name: type`.
    pub params: Vec<String>,
    /// Its return type (`()` for none).
    pub returns: String,
    /// Its documentation, one line each (without `///`).
    pub doc: Vec<String>,
}

/// Every function Thera registers (not Rhai's standard library), in the
/// order of name, then parameter count, then parameters.
pub fn functions(kinds: &[&'static dyn DeviceKind]) -> Vec<ApiFn> {
    let engine = api_engine(kinds);
    let meta: Value =
        serde_json::from_str(&engine.gen_fn_metadata_to_json(false).unwrap_or_default())
            .unwrap_or(Value::Null);
    let mut out: Vec<ApiFn> = meta["functions"]
        .as_array()
        .map(|a| a.as_slice())
        .unwrap_or_default()
        .iter()
        .map(|f| {
            let name = f["name"].as_str().unwrap_or("");
            let (accessor, name) = if name == "index$get$" {
                ("index get", "[]")
            } else if name == "index$set$" {
                ("index set", "[]")
            } else if let Some(p) = name.strip_prefix("get$") {
                ("get", p)
            } else if let Some(p) = name.strip_prefix("set$") {
                ("set", p)
            } else {
                ("", name)
            };
            ApiFn {
                name: name.to_string(),
                accessor,
                params: f["params"]
                    .as_array()
                    .map(|a| a.as_slice())
                    .unwrap_or_default()
                    .iter()
                    .map(|p| {
                        format!(
                            "{}: {}",
                            p["name"].as_str().unwrap_or("_"),
                            p["type"].as_str().unwrap_or("?")
                        )
                    })
                    .collect(),
                returns: f["returnType"].as_str().unwrap_or("()").to_string(),
                doc: f["docComments"]
                    .as_array()
                    .map(|a| a.as_slice())
                    .unwrap_or_default()
                    .iter()
                    .filter_map(Value::as_str)
                    .flat_map(str::lines)
                    .map(|l| l.trim_start_matches("///").trim().to_string())
                    .collect(),
            }
        })
        .collect();
    // The parameters last: two functions of one name and arity (`log(x)`,
    // `log(message)`) come in a fixed order.
    out.sort_by(|a, b| {
        (
            a.accessor.is_empty(),
            &a.name,
            a.params.len(),
            a.accessor,
            &a.params,
        )
            .cmp(&(
                b.accessor.is_empty(),
                &b.name,
                b.params.len(),
                b.accessor,
                &b.params,
            ))
    });
    out
}

/// The script API as Markdown: the global functions, the device handle's
/// properties and the motion primitives, each with its signature and
/// documentation, then each device kind's modes and limited channels.
pub fn markdown(kinds: &[&'static dyn DeviceKind]) -> String {
    let fns = functions(kinds);
    let primitive = |f: &ApiFn| {
        kinds
            .iter()
            .any(|k| k.spec().primitives.iter().any(|p| p.name == f.name))
    };
    let mut s = String::from(
        "# The Thera script API\n\n\
         Written by `thera api --markdown` from the engine's own registration of the API \
         (`cargo test` fails when this file is not what it writes). Protocols are Rhai scripts; \
         angles are in deg, time in s, force in N, torque in Nm, lengths in m. \
         `thera api --definitions DIR` writes the same as Rhai definition files for an editor.\n\n\
         Sandbox: no imports, no `eval`, no wall clock, strict variables; bounded call depth, \
         string, array and map sizes, and operations between two blocking calls. Every way out \
         of a script (its end, `abort`, an error, a limit, Ctrl-C) ends in a protective stop.\n",
    );
    let signature = |f: &ApiFn| {
        let ret = if f.returns == "()" {
            String::new()
        } else {
            format!(" -> {}", f.returns)
        };
        format!("{}({}){ret}", f.name, f.params.join(", "))
    };
    let section = |s: &mut String, title: &str, list: &[&ApiFn]| {
        let _ = write!(s, "\n## {title}\n");
        for f in list {
            let _ = write!(s, "\n### `{}`\n\n", signature(f));
            for l in &f.doc {
                let _ = writeln!(s, "{l}");
            }
        }
    };
    let globals: Vec<&ApiFn> = fns
        .iter()
        .filter(|f| f.accessor.is_empty() && !primitive(f))
        .collect();
    section(&mut s, "Functions", &globals);
    s.push_str(
        "\n## Device properties\n\n\
         Read as `dev.name`; those with a setter are assigned as `dev.name = value` \
         (validated against their range).\n",
    );
    for f in fns.iter().filter(|f| f.accessor.starts_with("index")) {
        let _ = write!(s, "\n- {}", f.doc.join(" "));
    }
    s.push_str("\n\nWhat each property is on each device kind:\n");
    for f in fns.iter().filter(|f| f.accessor == "get") {
        let settable = fns.iter().any(|g| {
            g.accessor == "set"
                && g.name == f.name
                && !g.doc.first().is_some_and(|d| d.starts_with("Read-only"))
        });
        let _ = write!(
            s,
            "\n### `dev.{}` : {}{}\n\n",
            f.name,
            f.returns,
            if settable { " (settable)" } else { "" }
        );
        for l in &f.doc {
            let _ = writeln!(s, "- {l}");
        }
    }
    let prims: Vec<&ApiFn> = fns
        .iter()
        .filter(|f| f.accessor.is_empty() && primitive(f))
        .collect();
    section(&mut s, "Motion primitives", &prims);
    s.push_str("\n## Device kinds\n");
    for k in kinds {
        let d = k.spec();
        let _ = write!(s, "\n### {}\n\n{}\n\n", d.kind, d.doc);
        let _ = writeln!(
            s,
            "- modes: {}",
            d.modes
                .iter()
                .map(|m| format!("`{}` ({})", m.name, m.doc))
                .collect::<Vec<_>>()
                .join("; ")
        );
        let _ = writeln!(
            s,
            "- `limit()` channels: {}",
            d.limits
                .iter()
                .map(|l| format!("`{}` ({} .. {})", l.channel, l.hw_min, l.hw_max))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    s
}
