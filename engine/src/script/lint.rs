//! The lints of `thera check`: what a protocol's text says that is likely
//! not what its author meant, found before it runs — each with a code, its
//! place, one line of why and one of how to fix it.
//!
//! | code | what |
//! |------|------|
//! | E001 | a parameter's default outside its own `min` .. `max` (an error) |
//! | E002 | a `limit()` window that excludes the device's safe state (an error: `limit()` refuses it) |
//! | W001 | a motion on a channel whose limit the protocol never narrows before it |
//! | W002 | a `wait_until` without a timeout, or with one longer than the protocol's own duration |
//! | W003 | a parameter declared but never used |
//! | W004 | two phases of the same name |
//! | W005 | a literal target outside the envelope in force there (hardware, patient, protocol) |
//! | W006 | a motion whose distance and duration ask for more speed than the device allows |
//! | W007 | a mode change inside a `wait_until` condition, in the middle of what it waits on |
//!
//! The analysis reads the AST as written: devices are the names bound to
//! `device("…")`, values are literal numbers or names bound to literal
//! numbers or to `param(…)` (its default, or the session's `--set`). What it
//! cannot decide from the text it does not claim. `// thera: allow(W001)` on
//! the line above a finding silences it (several codes: `allow(W001, W005)`).

use std::collections::BTreeMap;

use rhai::{ASTNode, Dynamic, Expr, Position, Stmt, AST};

use super::number;
use crate::device::DeviceKind;
use crate::spec::{DeviceSpec, LimitKind};

/// One finding.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    /// `W001` …, `E001` …
    pub code: &'static str,
    /// An error (the protocol is refused), not a warning.
    pub error: bool,
    /// Line, 1-based.
    pub line: usize,
    /// Column, 1-based.
    pub column: usize,
    /// What is wrong, in one line.
    pub message: String,
    /// How to fix it, in one line.
    pub help: String,
}

/// What the lints are told beyond the protocol's text.
pub struct LintInput<'a> {
    /// The protocol's source.
    pub source: &'a str,
    /// Its AST.
    pub ast: &'a AST,
    /// The session's devices (name, kind), as prepared.
    pub devices: &'a [(String, &'static dyn DeviceKind)],
    /// Each device kind's limits as the patient's profile narrows them:
    /// (kind, channel, min, max).
    pub patient_limits: &'a [(String, String, f64, f64)],
    /// The session's `--set` values.
    pub sets: &'a BTreeMap<String, f64>,
    /// The protocol's own duration, s, from its dry-run (if it ran).
    pub duration_s: Option<f64>,
}

/// A place in the source, ordered.
type At = (usize, usize);

fn at(p: Position) -> At {
    (p.line().unwrap_or(0), p.position().unwrap_or(0))
}

/// A method call on a name: `dev.move_to(…)`.
struct Call {
    var: String,
    name: String,
    args: Vec<Expr>,
    pos: At,
}

/// An assignment to a property of a name: `dev.mode = …`.
struct SetProp {
    var: String,
    prop: String,
    value: Expr,
    pos: At,
}

/// A `param(…)` bound to a name.
struct ParamBinding {
    var: String,
    name: String,
    pos: At,
    default: Option<f64>,
    min: Option<f64>,
    max: Option<f64>,
}

/// What one walk of the AST collects.
#[derive(Default)]
struct Facts {
    devices: BTreeMap<String, String>,
    consts: BTreeMap<String, f64>,
    params: Vec<ParamBinding>,
    used: Vec<(String, At)>,
    calls: Vec<Call>,
    sets: Vec<SetProp>,
    phases: Vec<(String, At)>,
    /// `wait_until` calls: position, condition's span (from, to), timeout.
    waits: Vec<(At, (At, At), Option<Expr>)>,
}

/// The literal number of `e`.
fn literal(e: &Expr) -> Option<f64> {
    match e {
        Expr::IntegerConstant(i, _) => Some(*i as f64),
        Expr::FloatConstant(f, _) => Some(**f),
        _ => None,
    }
}

/// The name `e` reads, if it reads one.
fn variable(e: &Expr) -> Option<String> {
    match e {
        Expr::Variable(v, _, _) => Some(v.1.to_string()),
        _ => None,
    }
}

/// Where `e` starts: a condition's span begins there.
fn closure_start(e: &Expr) -> At {
    at(e.start_position())
}

impl Facts {
    fn collect(ast: &AST, sets: &BTreeMap<String, f64>) -> Facts {
        let mut f = Facts::default();
        // Bindings first, in their own pass: a later walk resolves names.
        for stmt in ast.statements() {
            if let Stmt::Var(x, _, _) = stmt {
                let (ident, value) = (&x.0, &x.1);
                let var = ident.name.to_string();
                if let Some(v) = literal(value) {
                    f.consts.insert(var.clone(), v);
                }
                if let Expr::FnCall(call, pos) = value {
                    let lit = call.args.first().and_then(|a| match a {
                        Expr::StringConstant(s, _) => Some(s.to_string()),
                        _ => None,
                    });
                    match (call.name.as_str(), lit) {
                        ("device", Some(name)) => {
                            f.devices.insert(var.clone(), name);
                        }
                        ("param", Some(name)) => {
                            let default = call.args.get(1).and_then(literal);
                            let opts = call
                                .args
                                .get(2)
                                .and_then(|e| e.get_literal_value(None))
                                .and_then(|d: Dynamic| d.try_cast::<rhai::Map>());
                            let bound =
                                |k: &str| opts.as_ref().and_then(|m| m.get(k)).and_then(number);
                            if let Some(v) = sets.get(&name).copied().or(default) {
                                f.consts.insert(var.clone(), v);
                            }
                            f.params.push(ParamBinding {
                                var,
                                name,
                                pos: at(*pos),
                                default,
                                min: bound("min"),
                                max: bound("max"),
                            });
                        }
                        _ => {}
                    }
                }
            }
        }
        // Names assigned again somewhere hold no one value the text decides.
        let mut mutated: Vec<String> = Vec::new();
        ast.walk(&mut |path: &[ASTNode]| {
            match path.last() {
                Some(ASTNode::Expr(Expr::Variable(v, _, pos))) => {
                    f.used.push((v.1.to_string(), at(*pos)));
                }
                Some(ASTNode::Expr(Expr::Dot(bin, _, _))) => {
                    if let (Some(var), Expr::MethodCall(call, pos)) = (variable(&bin.lhs), &bin.rhs)
                    {
                        f.calls.push(Call {
                            var,
                            name: call.name.to_string(),
                            args: call.args.to_vec(),
                            pos: at(*pos),
                        });
                    }
                }
                Some(ASTNode::Stmt(Stmt::Assignment(x))) => {
                    if let Some(v) = variable(&x.1.lhs) {
                        mutated.push(v);
                    }
                    if let Expr::Dot(dot, _, _) = &x.1.lhs {
                        if let (Some(var), Expr::Property(p, pos)) = (variable(&dot.lhs), &dot.rhs)
                        {
                            f.sets.push(SetProp {
                                var,
                                prop: p.2.to_string(),
                                value: x.1.rhs.clone(),
                                pos: at(*pos),
                            });
                        }
                    }
                }
                Some(ASTNode::Expr(Expr::FnCall(call, pos)))
                | Some(ASTNode::Stmt(Stmt::FnCall(call, pos))) => match call.name.as_str() {
                    "phase" => {
                        if let Some(Expr::StringConstant(s, p)) = call.args.first() {
                            f.phases.push((s.to_string(), at(*p)));
                        }
                    }
                    "wait_until" => {
                        let from = call.args.first().map_or(at(*pos), closure_start);
                        let to = call
                            .args
                            .get(1)
                            .map_or((usize::MAX, usize::MAX), |t| at(t.start_position()));
                        f.waits
                            .push((at(*pos), (from, to), call.args.get(1).cloned()));
                    }
                    _ => {}
                },
                _ => {}
            }
            true
        });
        for v in &mutated {
            f.consts.remove(v);
        }
        f.calls.sort_by_key(|c| c.pos);
        f.sets.sort_by_key(|s| s.pos);
        f
    }

    /// Whether the name `var` is bound to the session's device `device`.
    fn is_device(&self, var: &str, device: &str) -> bool {
        self.devices.get(var).map(String::as_str) == Some(device)
    }

    /// The value of `e`: a literal, or a name bound to one (or to a
    /// parameter, its value for this session).
    fn value(&self, e: &Expr) -> Option<f64> {
        literal(e).or_else(|| variable(e).and_then(|v| self.consts.get(&v).copied()))
    }
}

/// The envelope of `spec`'s limit `channel` in force at `pos`: the
/// hardware's, narrowed by the patient's profile and by the literal
/// `limit()` calls on the device before `pos`; and each part, for the text.
struct InForce {
    range: (f64, f64),
    hardware: (f64, f64),
    patient: Option<(f64, f64)>,
    protocol: Option<(f64, f64)>,
}

fn in_force(
    facts: &Facts,
    input: &LintInput,
    device: &str,
    spec: &DeviceSpec,
    channel: &str,
    pos: At,
) -> Option<InForce> {
    let l = spec.limits.iter().find(|l| l.channel == channel)?;
    let hardware = (l.hw_min, l.hw_max);
    let mut range = hardware;
    let patient = input
        .patient_limits
        .iter()
        .find(|(k, c, _, _)| k == spec.kind && c == channel)
        .map(|(_, _, a, b)| (*a, *b));
    if let Some((a, b)) = patient {
        range = (range.0.max(a), range.1.min(b));
    }
    let mut protocol = None;
    for c in facts
        .calls
        .iter()
        .filter(|c| c.name == "limit" && c.pos < pos && facts.is_device(&c.var, device))
    {
        let ch = match c.args.first() {
            Some(Expr::StringConstant(s, _)) => s.as_str(),
            _ => continue,
        };
        if ch != channel {
            continue;
        }
        if let (Some(a), Some(b)) = (
            c.args.get(1).and_then(|e| facts.value(e)),
            c.args.get(2).and_then(|e| facts.value(e)),
        ) {
            range = (range.0.max(a), range.1.min(b));
            protocol = Some((a, b));
        }
    }
    Some(InForce {
        range,
        hardware,
        patient,
        protocol,
    })
}

/// `a .. b` as text.
fn span_text((a, b): (f64, f64)) -> String {
    format!(
        "{} .. {}",
        crate::event::fmt_num(a),
        crate::event::fmt_num(b)
    )
}

/// Every finding in `input`, in order of place, without those an
/// `allow` comment silences.
pub fn lint(input: &LintInput) -> Vec<Finding> {
    let facts = Facts::collect(input.ast, input.sets);
    let mut out = Vec::new();
    let mut push = |code: &'static str, error: bool, pos: At, message: String, help: String| {
        out.push(Finding {
            code,
            error,
            line: pos.0,
            column: pos.1,
            message,
            help,
        });
    };
    let spec_of = |var: &str| -> Option<(&str, &'static DeviceSpec)> {
        let name = facts.devices.get(var)?;
        input
            .devices
            .iter()
            .find(|(n, _)| n == name)
            .map(|(n, k)| (n.as_str(), k.spec()))
    };

    // E001: a default outside its own range.
    for p in &facts.params {
        if let Some(d) = p.default {
            let below = p.min.is_some_and(|m| d < m);
            let above = p.max.is_some_and(|m| d > m);
            if below || above {
                push(
                    "E001",
                    true,
                    p.pos,
                    format!(
                        "parameter `{}` has its default {} outside its own range {} .. {}",
                        p.name,
                        crate::event::fmt_num(d),
                        p.min.map_or("-inf".into(), crate::event::fmt_num),
                        p.max.map_or("inf".into(), crate::event::fmt_num)
                    ),
                    "make the default a value the parameter accepts, or widen min/max".into(),
                );
            }
        }
    }

    // E002: a window without the device's safe state in it.
    for c in facts.calls.iter().filter(|c| c.name == "limit") {
        let Some((device, spec)) = spec_of(&c.var) else {
            continue;
        };
        let Some(Expr::StringConstant(channel, _)) = c.args.first() else {
            continue;
        };
        let (Some(li), Some(a), Some(b)) = (
            spec.limit_index(channel),
            c.args.get(1).and_then(|e| facts.value(e)),
            c.args.get(2).and_then(|e| facts.value(e)),
        ) else {
            continue;
        };
        let Some(before) = in_force(&facts, input, device, spec, channel, c.pos) else {
            continue;
        };
        let (lo, hi) = (before.range.0.max(a), before.range.1.min(b));
        if lo >= hi {
            continue;
        }
        if let Some(why) = spec.window_excludes_safe_state(li, lo, hi) {
            push(
                "E002",
                true,
                c.pos,
                format!("{}.limit(\"{channel}\", …): {why}", c.var),
                "a stop must be able to reach the safe state inside the window: widen it to contain that value".into(),
            );
        }
    }

    // W003: declared, never used.
    for p in &facts.params {
        if !facts.used.iter().any(|(v, _)| *v == p.var) {
            push(
                "W003",
                false,
                p.pos,
                format!(
                    "parameter `{}` is declared (as `{}`) but never used",
                    p.name, p.var
                ),
                format!(
                    "use `{}` where the protocol needs it, or remove the declaration",
                    p.var
                ),
            );
        }
    }

    // W004: a phase name twice.
    for (i, (name, pos)) in facts.phases.iter().enumerate() {
        if let Some((_, first)) = facts.phases[..i].iter().find(|(n, _)| n == name) {
            push(
                "W004",
                false,
                *pos,
                format!(
                    "a second phase named \"{name}\" (the first is at {}:{}): the report and the timeline cannot tell them apart",
                    first.0, first.1
                ),
                "give each phase its own name".into(),
            );
        }
    }

    // W002: wait_until without a timeout, or with one beyond the protocol.
    for (pos, _, timeout) in &facts.waits {
        match timeout {
            None => push(
                "W002",
                false,
                *pos,
                "wait_until without a timeout: a condition that never holds would wait for ever"
                    .into(),
                "give the longest wait that makes sense: wait_until(|| condition, seconds)".into(),
            ),
            Some(t) => {
                if let (Some(v), Some(d)) = (facts.value(t), input.duration_s) {
                    if v > d {
                        push(
                            "W002",
                            false,
                            *pos,
                            format!(
                                "wait_until's timeout, {} s, is longer than the whole protocol ({} s in its dry-run)",
                                crate::event::fmt_num(v),
                                crate::event::fmt_num(d)
                            ),
                            "a timeout that cannot be reached means no timeout: give the longest wait that makes sense".into(),
                        );
                    }
                }
            }
        }
    }

    // W007: a mode change inside a wait_until condition.
    for s in facts.sets.iter().filter(|s| s.prop == "mode") {
        if facts
            .waits
            .iter()
            .any(|(_, (from, to), _)| s.pos >= *from && s.pos < *to)
        {
            push(
                "W007",
                false,
                s.pos,
                format!(
                    "{}.mode is changed inside a wait_until condition: it would switch at whichever script period the condition is evaluated, in the middle of what the device is doing",
                    s.var
                ),
                "change the mode before or after the wait, where the motion starts or has ended".into(),
            );
        }
    }

    // W001, W005, W006: motions.
    let mut last_target: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    let mut unnarrowed_told: std::collections::BTreeSet<(String, String)> = Default::default();
    for c in &facts.calls {
        let Some((device, spec)) = spec_of(&c.var) else {
            continue;
        };
        let Some(prim) = spec
            .primitives
            .iter()
            .find(|p| p.name == c.name && p.args.len() == c.args.len())
        else {
            continue;
        };
        if prim.tracking.is_empty() {
            continue;
        }
        let targets: Vec<Option<f64>> = c
            .args
            .iter()
            .take(prim.tracking.len())
            .map(|e| facts.value(e))
            .collect();
        // W001 once a channel: at the first motion that moves it unnarrowed.
        let open: Vec<&str> = prim
            .tracking
            .iter()
            .map(|(_, m)| *m)
            .filter(|m| !unnarrowed_told.contains(&(device.to_string(), m.to_string())))
            .filter(|m| {
                !facts.calls.iter().any(|l| {
                    l.name == "limit"
                        && l.pos < c.pos
                        && facts.is_device(&l.var, device)
                        && matches!(l.args.first(), Some(Expr::StringConstant(s, _)) if s.as_str() == *m)
                })
            })
            .collect();
        if !open.is_empty() {
            push(
                "W001",
                false,
                c.pos,
                format!(
                    "{}.{} moves {}, and the protocol narrows no limit on {} before here: only the hardware's and the patient's envelope hold the motion",
                    c.var,
                    c.name,
                    open.iter().map(|m| format!("`{m}`")).collect::<Vec<_>>().join(" and "),
                    if open.len() == 1 { "it" } else { "them" }
                ),
                format!(
                    "narrow {} to what the exercise needs first: {}",
                    if open.len() == 1 { "it" } else { "them" },
                    open.iter()
                        .map(|m| format!("{}.limit(\"{m}\", MIN, MAX)", c.var))
                        .collect::<Vec<_>>()
                        .join("; ")
                ),
            );
            for m in open {
                unnarrowed_told.insert((device.to_string(), m.to_string()));
            }
        }
        for (k, (_, measured)) in prim.tracking.iter().enumerate() {
            // Literal targets compare with the envelope in force (literal
            // ones only: a computed target is not judged here).
            let Some(Some(target)) = targets.get(k) else {
                continue;
            };
            if let Some(env) = in_force(&facts, input, device, spec, measured, c.pos) {
                if *target < env.range.0 || *target > env.range.1 {
                    let unit = spec
                        .channel_index(measured)
                        .map_or("", |i| spec.telemetry_column(i).1);
                    let mut parts = vec![format!("hardware {}", span_text(env.hardware))];
                    if let Some(p) = env.patient {
                        parts.push(format!("patient {}", span_text(p)));
                    }
                    if let Some(p) = env.protocol {
                        parts.push(format!("this protocol {}", span_text(p)));
                    }
                    push(
                        "W005",
                        false,
                        at(c.args[k].start_position()),
                        format!(
                            "{}.{} target {} {unit} lies outside the {measured} envelope in force here, {} {unit} ({}): the engine would clamp it",
                            c.var,
                            c.name,
                            crate::event::fmt_num(*target),
                            span_text(env.range),
                            parts.join(", ")
                        ),
                        format!("aim inside {} {unit}", span_text(env.range)),
                    );
                }
            }
        }
        // W006: speed, from the previous literal target of this device.
        let duration = c.args.last().and_then(|e| facts.value(e));
        let now: Option<Vec<f64>> = targets.iter().copied().collect();
        if let (Some(now), Some(d), Some(before)) = (&now, duration, last_target.get(device)) {
            let dist = now
                .iter()
                .zip(before)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            if d > 0.0 {
                let asked = dist / d;
                let unit = spec
                    .channel_index(prim.tracking[0].1)
                    .map_or("", |i| spec.telemetry_column(i).1);
                // The cap: the speed parameter as last set, else its default;
                // and every speed envelope in force.
                let mut caps: Vec<(f64, String)> = Vec::new();
                if let Some(name) = prim.speed_param {
                    let set = facts
                        .sets
                        .iter()
                        .rfind(|s| {
                            s.prop == name && s.pos < c.pos && facts.is_device(&s.var, device)
                        })
                        .and_then(|s| facts.value(&s.value));
                    let default = spec
                        .params
                        .iter()
                        .find(|p| p.name == name)
                        .map(|p| p.default);
                    if let Some(v) = set.or(default) {
                        caps.push((v, format!("{}.{name}, {}", c.var, crate::event::fmt_num(v))));
                    }
                }
                for l in spec.limits.iter().filter(|l| l.kind == LimitKind::Speed) {
                    if let Some(env) = in_force(&facts, input, device, spec, l.channel, c.pos) {
                        let v = env.range.0.abs().min(env.range.1.abs());
                        caps.push((
                            v,
                            format!("the {} envelope, {}", l.channel, crate::event::fmt_num(v)),
                        ));
                    }
                }
                if let Some((cap, what)) = caps.iter().min_by(|a, b| a.0.total_cmp(&b.0)) {
                    if asked > *cap * (1.0 + 1e-9) {
                        push(
                            "W006",
                            false,
                            c.pos,
                            format!(
                                "{}.{} asks for {} {unit}/s ({} {unit} in {} s), more than the device allows ({what} {unit}/s): it would take {} s, not {}",
                                c.var,
                                c.name,
                                crate::event::fmt_num(asked),
                                crate::event::fmt_num(dist),
                                crate::event::fmt_num(d),
                                crate::event::fmt_num(dist / cap),
                                crate::event::fmt_num(d)
                            ),
                            format!(
                                "give it at least {} s, or raise the cap within its range",
                                crate::event::fmt_num(dist / cap)
                            ),
                        );
                    }
                }
            }
        }
        match now {
            Some(now) => {
                last_target.insert(device.to_string(), now);
            }
            None => {
                last_target.remove(device);
            }
        }
    }

    out.retain(|f| !allowed(input.source, f));
    out.sort_by_key(|f| (f.line, f.column, f.code));
    out
}

/// Whether the line above `f` says `// thera: allow(CODE)` for its code.
fn allowed(source: &str, f: &Finding) -> bool {
    let Some(above) = f.line.checked_sub(2).and_then(|i| source.lines().nth(i)) else {
        return false;
    };
    let Some(rest) = above.trim().strip_prefix("// thera: allow(") else {
        return false;
    };
    rest.trim_end()
        .trim_end_matches(')')
        .split(',')
        .any(|c| c.trim() == f.code)
}
