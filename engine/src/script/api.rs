//! The script API (contract 6) bound to a [`Host`]: the sandboxed engine
//! every protocol is compiled with, and the functions, properties and
//! motion primitives a protocol calls, each a thin shell over the host.
//!
//! Every function is registered with its parameters' names and types and
//! its documentation (rhai's `metadata`), so that the editor definitions
//! and the Markdown reference ([`super::reference`]) are read off the very
//! registration a protocol runs against, and cannot drift from it.

use std::cell::RefCell;
use std::rc::Rc;
use std::sync::atomic::Ordering;

use rhai::{
    Dynamic, Engine, EvalAltResult, FnPtr, FuncRegistration, ImmutableString, Map,
    NativeCallContext, Position,
};

use super::{
    err, innermost, number, Backend, DeviceHandle, Halt, Host, ParamLiteral, ProtocolParam,
    RResult, ScriptLimits,
};
use crate::control::Command;
use crate::device::{Activity, DeviceKind};
use crate::event::EventKind;
use crate::supervisor::StopCause;

/// Build the sandboxed engine with the script API bound to `host`.
pub fn build_engine<B: Backend + 'static>(
    host: Rc<RefCell<Host<B>>>,
    kinds: &[&'static dyn DeviceKind],
) -> Engine {
    let limits = host.borrow().limits;
    let mut engine = sandboxed_engine(limits);
    register_api(&mut engine, host, kinds);
    engine
}

/// The sandboxed engine without the script API: everything a protocol can
/// be compiled with (no file imports, no `eval`, strict variables, the
/// size and depth limits). The API is added by [`register_api`], possibly
/// after the protocol was compiled.
pub fn sandboxed_engine(limits: ScriptLimits) -> Engine {
    let mut engine = Engine::new();
    engine.set_module_resolver(rhai::module_resolvers::DummyModuleResolver::new());
    engine.disable_symbol("eval");
    engine.set_strict_variables(true);
    engine.set_max_call_levels(limits.max_call_levels);
    engine.set_max_expr_depths(limits.max_expr_depth.0, limits.max_expr_depth.1);
    engine.set_max_string_size(limits.max_string);
    engine.set_max_array_size(limits.max_array);
    engine.set_max_map_size(limits.max_map);
    engine.set_max_operations(0);
    register_math(&mut engine);
    engine
}

/// Rhai's floating-point functions (`sin` … `log`) in place of its
/// standard package's, which call the host's C library: computed by
/// [`crate::math`], so that a protocol's arithmetic gives the same bits on
/// every host, as the devices' does. Same names, parameters and meaning
/// (`atan(y, x)` the angle of (x, y), `log(x)` base 10); registered
/// functions take precedence over the package's.
fn register_math(engine: &mut Engine) {
    use crate::math;
    type Unary = (&'static str, &'static str, fn(f64) -> f64);
    type Binary = (
        &'static str,
        [&'static str; 3],
        &'static str,
        fn(f64, f64) -> f64,
    );
    let unary: [Unary; 15] = [
        ("sin", "Sine of `x`, radians.", math::sin),
        ("cos", "Cosine of `x`, radians.", math::cos),
        ("tan", "Tangent of `x`, radians.", math::tan),
        ("sinh", "Hyperbolic sine of `x`.", math::sinh),
        ("cosh", "Hyperbolic cosine of `x`.", math::cosh),
        ("tanh", "Hyperbolic tangent of `x`.", math::tanh),
        ("asin", "Arcsine of `x`, radians.", math::asin),
        ("acos", "Arccosine of `x`, radians.", math::acos),
        ("atan", "Arctangent of `x`, radians.", math::atan),
        ("asinh", "Inverse hyperbolic sine of `x`.", math::asinh),
        ("acosh", "Inverse hyperbolic cosine of `x`.", math::acosh),
        ("atanh", "Inverse hyperbolic tangent of `x`.", math::atanh),
        ("exp", "e to the power `x`.", math::exp),
        ("ln", "Natural logarithm of `x`.", math::ln),
        ("log", "Logarithm of `x` to base 10.", math::log10),
    ];
    const SAME: &str = "Computed in pure Rust (libm): the same bits on every host.";
    for (name, doc, f) in unary {
        documented(name, &["x: float", "float"], &[doc, SAME]).register_into_engine(engine, f);
    }
    let binary: [Binary; 3] = [
        (
            "atan",
            ["y: float", "x: float", "float"],
            "The angle of the point (`x`, `y`), radians in -PI ..= PI.",
            math::atan2,
        ),
        (
            "hypot",
            ["x: float", "y: float", "float"],
            "The length of (`x`, `y`).",
            math::hypot,
        ),
        (
            "log",
            ["x: float", "base: float", "float"],
            "Logarithm of `x` to `base`.",
            |x, base| math::ln(x) / math::ln(base),
        ),
    ];
    for (name, params, doc, f) in binary {
        documented(name, &params, &[doc, SAME]).register_into_engine(engine, f);
    }
    // `**` with a float exponent: Rhai's built-in operator calls `powf`.
    // An operator can be registered only when built-in operators are not
    // taken first ("fast operators").
    engine.set_fast_operators(false);
    documented(
        "**",
        &["x: float", "y: float", "float"],
        &["`x` to the power `y`.", SAME],
    )
    .register_into_engine(engine, math::powf);
    documented(
        "**",
        &["x: int", "y: float", "float"],
        &["`x` to the power `y`.", SAME],
    )
    .register_into_engine(engine, |x: i64, y: f64| math::powf(x as f64, y));
}

/// A registration of `name` with its parameters (`name: type`, the return
/// type last) and its documentation, one `///` line each.
fn documented(name: &str, params: &[&str], doc: &[&str]) -> FuncRegistration {
    FuncRegistration::new(name)
        .with_params_info(params)
        .with_comments([doc_comment(doc)])
}

/// One documentation line a device kind: `knee: hold, transparent, …`.
fn per_kind(
    kinds: &[&'static dyn DeviceKind],
    names: impl Fn(&crate::spec::DeviceSpec) -> Vec<&'static str>,
) -> Vec<String> {
    kinds
        .iter()
        .map(|k| {
            let s = k.spec();
            format!("{}: {}", s.kind, names(s).join(", "))
        })
        .collect()
}

/// Documentation lines as one `///` comment, as rhai's metadata keeps it.
fn doc_comment<S: AsRef<str>>(lines: &[S]) -> String {
    lines
        .iter()
        .map(|l| format!("/// {}", l.as_ref()))
        .collect::<Vec<_>>()
        .join("\n")
}

/// What the script API says of a device property `name` on each kind that
/// has it: telemetry (unit, doc), an actuator's command, a parameter (unit,
/// range, default, doc), as documentation lines; and whether any kind lets
/// a script set it.
fn property_doc(kinds: &[&'static dyn DeviceKind], name: &str) -> (Vec<String>, bool) {
    let mut doc = Vec::new();
    let mut settable = false;
    for k in kinds {
        let s = k.spec();
        if let Some(c) = s.channels.iter().find(|c| c.name == name) {
            doc.push(format!(
                "{}: telemetry, {} (read-only). {}",
                s.kind, c.unit, c.doc
            ));
        }
        if let Some(a) = s.actuators.iter().find(|a| a.name == name) {
            doc.push(format!(
                "{}: actuator command as applied, {}, at most {} (read-only). {}",
                s.kind, a.unit, a.max, a.doc
            ));
        }
        if let Some(p) = s.params.iter().find(|p| p.name == name) {
            settable = true;
            doc.push(format!(
                "{}: parameter, {}, {} to {}, default {}{}. {}",
                s.kind,
                p.unit,
                p.min,
                p.max,
                p.default,
                if p.live {
                    "; the operator may step it live"
                } else {
                    ""
                },
                p.doc
            ));
        }
    }
    (doc, settable)
}

/// Bind the script API (contract 6) and the sandbox's operation budget to
/// `host` in an engine from [`sandboxed_engine`].
pub fn register_api<B: Backend + 'static>(
    engine: &mut Engine,
    host: Rc<RefCell<Host<B>>>,
    kinds: &[&'static dyn DeviceKind],
) {
    let limits = host.borrow().limits;

    {
        let h = host.clone();
        let (ops, mark, stop) = {
            let b = h.borrow();
            (
                b.ops.clone(),
                b.ops_mark.clone(),
                b.external_stop.flag.clone(),
            )
        };
        let budget = limits.max_ops_between_waits;
        engine.on_progress(move |n| {
            ops.set(n);
            if stop.load(Ordering::Relaxed) {
                return Some(Dynamic::from("the session is stopping".to_string()));
            }
            if n.saturating_sub(mark.get()) > budget {
                return Some(Dynamic::from(format!(
                    "the script ran {budget} operations without letting session time pass \
                     (an endless loop?); a protocol must wait, move or wait_until between long computations"
                )));
            }
            None
        });
    }

    {
        let h = host.clone();
        engine.on_print(move |s| {
            // A print cannot fail: past the budget it records nothing, and
            // the limit ends the script at its next step.
            let mut b = h.borrow_mut();
            if b.text_budget("print", s).is_ok() {
                b.send(Command::Event(EventKind::Log { msg: s.to_string() }));
            }
        });
        let h = host.clone();
        engine.on_debug(move |s, _, _| {
            let mut b = h.borrow_mut();
            if b.text_budget("debug", s).is_ok() {
                b.send(Command::Event(EventKind::Log { msg: s.to_string() }));
            }
        });
    }

    engine.register_type_with_name::<DeviceHandle>("Device");
    {
        let h = host.clone();
        documented(
            "to_string",
            &["dev: Device", "String"],
            &["The device's name and kind, as text: `device knee (knee)`."],
        )
        .register_into_engine(engine, move |d: &mut DeviceHandle| -> String {
            let b = h.borrow();
            format!("device {} ({})", b.device_name(*d), b.kind(*d).spec().kind)
        });
    }

    // device(name)
    {
        let h = host.clone();
        let kinds_text = kinds
            .iter()
            .map(|k| k.spec().kind)
            .collect::<Vec<_>>()
            .join(", ");
        let line = format!("The device kinds: {kinds_text}.");
        documented(
            "device",
            &["name: String", "Device"],
            &[
                "The session's device of that name (the rig's, or the kind's own name in a dry-run).",
                &line,
                "An unknown name is an error that lists the session's devices.",
            ],
        )
        .register_into_engine(engine, move |name: &str| -> RResult<DeviceHandle> {
            let b = h.borrow();
            match b.devices.iter().position(|(n, _)| n == name) {
                Some(index) => Ok(DeviceHandle { index }),
                None => err(format!(
                    "no device named \"{name}\" in this session; devices: {}",
                    b.devices
                        .iter()
                        .map(|(n, _)| n.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                )),
            }
        });
    }

    // Properties: telemetry (read), parameters (read/write), mode.
    {
        let h = host.clone();
        FuncRegistration::new_index_getter()
            .with_params_info(["this: Device", "property: String", "?"])
            .with_comments(["/// `dev[\"name\"]`: a property by its name, as `dev.name` reads it; an unknown name is an error that lists the device's channels and parameters."])
            .register_into_engine(
                engine,
                move |d: &mut DeviceHandle, prop: ImmutableString| -> RResult<Dynamic> {
                    h.borrow().get_prop(*d, &prop)
                },
            );
        let h = host.clone();
        FuncRegistration::new_index_setter()
            .with_params_info(["this: Device", "property: String", "value: ?", "()"])
            .with_comments(["/// `dev[\"name\"] = value`: a parameter or the mode set by its name, as `dev.name = value` sets it; telemetry is read-only."])
            .register_into_engine(
                engine,
                move |d: &mut DeviceHandle, prop: ImmutableString, v: Dynamic| -> RResult<()> {
                    h.borrow_mut().set_prop(*d, &prop, v)
                },
            );
        // The same properties as named getters and setters: Rhai finds a named
        // property by its hash at once, where the indexer is its fallback
        // after a failed lookup (a condition read 100 times a second pays
        // for that). The indexer stays for the error on an unknown name.
        // Telemetry has setters too, documented as read-only: assigning one
        // is an error that points at the property's name (the indexer's
        // fallback would point at the dot before it).
        let mut names: Vec<&'static str> = Vec::new();
        for k in kinds {
            let spec = k.spec();
            names.extend(spec.channels.iter().map(|c| c.name));
            names.extend(spec.actuators.iter().map(|a| a.name));
            names.extend(spec.params.iter().map(|p| p.name));
        }
        names.sort_unstable();
        names.dedup();
        let mut mode_doc =
            vec!["The device's mode (a string); assigning one switches to it.".to_string()];
        mode_doc.extend(per_kind(kinds, |s| {
            s.modes.iter().map(|m| m.name).collect()
        }));
        let special: [(&'static str, Vec<String>, &str, bool); 2] = [
            ("mode", mode_doc, "String", true),
            (
                "stopped",
                vec!["True once the device's protective stop is latched (read-only).".into()],
                "bool",
                false,
            ),
        ];
        let mut props: Vec<(&'static str, Vec<String>, &str, bool)> = special.into();
        for name in names {
            let (doc, settable) = property_doc(kinds, name);
            props.push((name, doc, "float", settable));
        }
        for (name, doc, ty, settable) in props {
            let h = host.clone();
            FuncRegistration::new_getter(name)
                .with_params_info(["this: Device", ty])
                .with_comments([doc_comment(&doc)])
                .register_into_engine(engine, move |d: &mut DeviceHandle| -> RResult<Dynamic> {
                    h.borrow().get_prop(*d, name)
                });
            let h = host.clone();
            let value = format!("value: {ty}");
            let comment = if settable {
                doc_comment(&doc)
            } else {
                format!("/// Read-only: assigning `{name}` is an error that names the parameters.")
            };
            FuncRegistration::new_setter(name)
                .with_params_info(["this: Device", value.as_str(), "()"])
                .with_comments([comment])
                .register_into_engine(
                    engine,
                    move |d: &mut DeviceHandle, v: Dynamic| -> RResult<()> {
                        h.borrow_mut().set_prop(*d, name, v)
                    },
                );
        }
    }

    // limit(channel, min, max)
    {
        let h = host.clone();
        let mut doc = vec![
            "Narrow the envelope of a limited channel to min .. max for this protocol: within the hardware's and the patient's, never wider.".to_string(),
            "The window must hold the device's safe state (0 for a speed, and for a channel with a rest condition) and, once the device was measured, where it is now: a stop never moves a device into a window, so such a window is refused here.".to_string(),
            "The channels that have a limit:".to_string(),
        ];
        doc.extend(per_kind(kinds, |s| {
            s.limits.iter().map(|l| l.channel).collect()
        }));
        let lines: Vec<&str> = doc.iter().map(String::as_str).collect();
        documented(
            "limit",
            &[
                "dev: Device",
                "channel: String",
                "min: float",
                "max: float",
                "()",
            ],
            &lines,
        )
        .register_into_engine(
            engine,
            move |d: &mut DeviceHandle, ch: &str, lo: Dynamic, hi: Dynamic| -> RResult<()> {
                h.borrow_mut().limit(*d, ch, &lo, &hi)
            },
        );
    }

    // Motion primitives, one registration per (name, arity) across every
    // kind, its parameters named after the first kind's.
    let mut seen: Vec<(&str, usize)> = Vec::new();
    for k in kinds {
        for p in k.spec().primitives {
            if seen.contains(&(p.name, p.args.len())) {
                continue;
            }
            seen.push((p.name, p.args.len()));
            let mut params = vec!["dev: Device".to_string()];
            params.extend(p.args.iter().map(|a| format!("{a}: float")));
            params.push("float".into());
            let mut doc = Vec::new();
            for other in kinds {
                let s = other.spec();
                if let Some(q) = s
                    .primitives
                    .iter()
                    .find(|q| q.name == p.name && q.args.len() == p.args.len())
                {
                    let what = q.doc.trim_end_matches('.');
                    doc.push(if q.tracking.is_empty() {
                        format!("{}.{}({}): {what}.", s.kind, q.name, q.args.join(", "))
                    } else {
                        format!(
                            "{}.{}({}): {what}. Returns how far the measured state ended from its reference{}.",
                            s.kind,
                            q.name,
                            q.args.join(", "),
                            tracking_note(s, q)
                        )
                    });
                }
            }
            let h = host.clone();
            let name = p.name;
            register_primitive(engine, name, &params, &doc, move |d, rest| {
                h.borrow_mut().primitive(d, name, rest)
            });
        }
    }

    // param(name, default[, options])
    {
        let h = host.clone();
        let f = move |name: &str, default: Dynamic, opts: Map| -> RResult<Dynamic> {
            declare_param(&h, name, default, opts)
        };
        documented(
            "param",
            &["name: String", "default: ?", "options: map", "?"],
            &[
                "A protocol parameter: its value for this session, the default unless `--set name=value` gives one.",
                "Options: #{ min, max, unit, doc }; the default and every --set must lie within min .. max.",
                "A whole-number default makes a whole-number parameter.",
            ],
        )
        .register_into_engine(engine, f);
        let h = host.clone();
        documented(
            "param",
            &["name: String", "default: ?", "?"],
            &["A protocol parameter without a range: its value for this session, the default unless `--set name=value` gives one."],
        )
        .register_into_engine(
            engine,
            move |name: &str, default: Dynamic| -> RResult<Dynamic> {
                declare_param(&h, name, default, Map::new())
            },
        );
    }

    // phase(name, body)
    {
        let h = host.clone();
        documented(
            "phase",
            &["name: String", "body: Fn", "?"],
            &[
                "A named phase: runs `body` (a closure, `|| { ... }`), recording when it begins and ends and how (ok, error, stopped).",
                "Returns what the body returns.",
            ],
        )
        .register_into_engine(
            engine,
            move |ctx: NativeCallContext, name: &str, body: FnPtr| -> RResult<Dynamic> {
                h.borrow_mut().check_stop()?;
                h.borrow_mut().send(Command::Event(EventKind::PhaseBegin {
                    name: name.to_string(),
                }));
                let r = body.call_within_context::<Dynamic>(&ctx, ());
                let status = match &r {
                    Ok(_) => "ok",
                    Err(e) if matches!(innermost(e), EvalAltResult::ErrorTerminated(..)) => {
                        "stopped"
                    }
                    Err(_) => "error",
                };
                h.borrow_mut().send(Command::Event(EventKind::PhaseEnd {
                    name: name.to_string(),
                    status,
                }));
                r
            },
        );
    }

    // wait(secs)
    {
        let h = host.clone();
        documented(
            "wait",
            &["secs: float", "()"],
            &["Let `secs` seconds of session time pass (script time: a pause holds it still)."],
        )
        .register_into_engine(engine, move |secs: Dynamic| -> RResult<()> {
            h.borrow().not_in_condition("wait()")?;
            let Some(s) = number(&secs).filter(|s| s.is_finite() && *s >= 0.0) else {
                return err(format!(
                    "wait(secs): secs must be a finite number >= 0, got {secs}"
                ));
            };
            let t_end = h.borrow().snap.script_t + s;
            loop {
                let now = h.borrow().snap.script_t;
                if now + 1e-9 >= t_end {
                    return h.borrow_mut().check_stop();
                }
                h.borrow_mut().step()?;
            }
        });
    }

    // wait_until(condition, timeout) -> bool
    {
        let h = host.clone();
        documented(
            "wait_until",
            &["condition: Fn", "timeout: float", "bool"],
            &[
                "Wait until `condition` (a closure returning true or false) holds, at most `timeout` seconds: true if it held in time.",
                "The condition is evaluated at the script rate (100 Hz) and may not wait or move.",
            ],
        )
        .register_into_engine(
            engine,
            move |ctx: NativeCallContext, cond: FnPtr, timeout: Dynamic| -> RResult<bool> {
                h.borrow().not_in_condition("wait_until()")?;
                let Some(s) = number(&timeout).filter(|s| s.is_finite() && *s >= 0.0) else {
                    return err(format!(
                        "wait_until(condition, timeout): timeout must be a finite number of seconds >= 0, got {timeout}"
                    ));
                };
                let t_end = h.borrow().snap.script_t + s;
                // The native form of this closure, if it has one, Rhai passes
                // exactly its captured variables and they are what it
                // expects; otherwise Rhai decides.
                let native = {
                    let host = h.borrow();
                    host.conditions
                        .get(cond.fn_name())
                        .filter(|c| c.params == cond.curry().len())
                        .and_then(|c| c.pred.bind(cond.curry(), &*host))
                };
                if let Some(b) = native {
                    h.borrow_mut().check_stop()?;
                    loop {
                        // `step` checks the stop flags after every step.
                        let host = h.borrow();
                        if b.eval(&host.snap) {
                            return Ok(true);
                        }
                        if host.snap.script_t + 1e-9 >= t_end {
                            return Ok(false);
                        }
                        drop(host);
                        h.borrow_mut().step()?;
                    }
                }
                loop {
                    h.borrow_mut().check_stop()?;
                    h.borrow_mut().in_condition += 1;
                    let v = cond.call_within_context::<Dynamic>(&ctx, ());
                    h.borrow_mut().in_condition -= 1;
                    let v = v?;
                    let Ok(b) = v.as_bool() else {
                        return err(format!(
                            "wait_until: the condition must return true or false, got {}",
                            v.type_name()
                        ));
                    };
                    if b {
                        return Ok(true);
                    }
                    if h.borrow().snap.script_t + 1e-9 >= t_end {
                        return Ok(false);
                    }
                    h.borrow_mut().step()?;
                }
            },
        );
    }

    {
        documented(
            "fmt",
            &["x: float", "decimals: int", "String"],
            &["`x` as text with `decimals` decimals (0 to 9): `fmt(3.14159, 1)` is \"3.1\"."],
        )
        .register_into_engine(engine, |x: Dynamic, decimals: i64| -> RResult<String> {
            let Some(v) = number(&x) else {
                return err(format!(
                    "fmt(x, decimals): x must be a number, got {}",
                    x.type_name()
                ));
            };
            let d = decimals.clamp(0, 9) as usize;
            Ok(format!("{v:.d$}"))
        });
        let h = host.clone();
        documented(
            "now",
            &["float"],
            &["Session time, s (script time: a pause holds it still)."],
        )
        .register_into_engine(engine, move || -> f64 { h.borrow().snap.script_t });
        let h = host.clone();
        documented(
            "log",
            &["message: ?", "()"],
            &["Record a line in the session's events (events.jsonl); shown in the monitor's event log and the report."],
        )
        .register_into_engine(engine, move |msg: Dynamic| -> RResult<()> {
            let msg = msg.to_string();
            let mut b = h.borrow_mut();
            b.text_budget("log", &msg)?;
            b.send(Command::Event(EventKind::Log { msg }));
            Ok(())
        });
        let h = host.clone();
        documented(
            "mark",
            &["label: ?", "()"],
            &["Record a mark: a labelled moment, drawn on the session page's plots."],
        )
        .register_into_engine(engine, move |label: Dynamic| -> RResult<()> {
            let label = label.to_string();
            let mut b = h.borrow_mut();
            b.text_budget("mark", &label)?;
            b.send(Command::Event(EventKind::Mark { label }));
            Ok(())
        });
        let h = host.clone();
        let accepted = format!(
            "Accepted: {}.",
            Activity::ALL
                .iter()
                .map(|(_, n)| *n)
                .collect::<Vec<_>>()
                .join(", ")
        );
        documented(
            "activity",
            &["name: String", "()"],
            &[
                "What the patient is asked to do now; drives the simulated patient, and is recorded on hardware.",
                &accepted,
            ],
        )
        .register_into_engine(engine, move |name: &str| -> RResult<()> {
            let Some(a) = Activity::parse(name) else {
                return err(format!(
                    "activity(\"{name}\"): unknown activity; accepted: {}",
                    Activity::ALL
                        .iter()
                        .map(|(_, n)| *n)
                        .collect::<Vec<_>>()
                        .join(", ")
                ));
            };
            h.borrow_mut().check_stop()?;
            h.borrow_mut().send(Command::Activity(a));
            Ok(())
        });
        let h = host.clone();
        documented(
            "abort",
            &["reason: ?", "()"],
            &["End the session with a protective stop, outcome `aborted`, recording the reason; it cannot be caught."],
        )
        .register_into_engine(engine, move |reason: Dynamic| -> RResult<()> {
            let mut b = h.borrow_mut();
            let reason = reason.to_string();
            b.send(Command::Event(EventKind::Abort {
                reason: reason.clone(),
            }));
            b.send(Command::Stop(StopCause::ScriptAbort));
            b.halt = Some(Halt::Aborted(reason.clone()));
            Err(Box::new(EvalAltResult::ErrorTerminated(
                Dynamic::from(format!("abort: {reason}")),
                Position::NONE,
            )))
        });
    }
}

/// What a primitive's tracking error is measured on, for its documentation.
fn tracking_note(s: &crate::spec::DeviceSpec, p: &crate::spec::PrimitiveSpec) -> String {
    if p.tracking.is_empty() {
        return String::new();
    }
    let unit = s
        .channel_index(p.tracking[0].1)
        .map_or("", |i| s.telemetry_column(i).1);
    format!(
        " ({}, {unit}; on target within {} {unit})",
        p.tracking
            .iter()
            .map(|(r, m)| format!("{r} - {m}"))
            .collect::<Vec<_>>()
            .join(", "),
        p.tolerance
    )
}

/// Register a motion primitive `name` of `params.len() - 2` arguments (the
/// device first, the return type last) as a typed function of that arity,
/// with its documentation; `f` gets the device and the arguments.
fn register_primitive(
    engine: &mut Engine,
    name: &str,
    params: &[String],
    doc: &[String],
    f: impl Fn(DeviceHandle, &[Dynamic]) -> RResult<Dynamic> + 'static,
) {
    let params: Vec<&str> = params.iter().map(String::as_str).collect();
    let lines: Vec<&str> = doc.iter().map(String::as_str).collect();
    let reg = documented(name, &params, &lines);
    match params.len().saturating_sub(2) {
        0 => {
            reg.register_into_engine(engine, move |d: &mut DeviceHandle| f(*d, &[]));
        }
        1 => {
            reg.register_into_engine(engine, move |d: &mut DeviceHandle, a: Dynamic| f(*d, &[a]));
        }
        2 => {
            reg.register_into_engine(
                engine,
                move |d: &mut DeviceHandle, a: Dynamic, b: Dynamic| f(*d, &[a, b]),
            );
        }
        3 => {
            reg.register_into_engine(
                engine,
                move |d: &mut DeviceHandle, a: Dynamic, b: Dynamic, c: Dynamic| f(*d, &[a, b, c]),
            );
        }
        _ => {
            reg.register_into_engine(
                engine,
                move |d: &mut DeviceHandle, a: Dynamic, b: Dynamic, c: Dynamic, e: Dynamic| {
                    f(*d, &[a, b, c, e])
                },
            );
        }
    }
}

fn declare_param<B: Backend>(
    h: &Rc<RefCell<Host<B>>>,
    name: &str,
    default: Dynamic,
    opts: Map,
) -> RResult<Dynamic> {
    let Some(def) = number(&default) else {
        return err(format!(
            "param(\"{name}\", default): default must be a number, got {}",
            default.type_name()
        ));
    };
    let opt_num = |k: &str| -> RResult<Option<f64>> {
        match opts.get(k) {
            None => Ok(None),
            Some(v) => match number(v) {
                Some(x) if x.is_finite() => Ok(Some(x)),
                _ => err(format!(
                    "param(\"{name}\"): option `{k}` must be a finite number"
                )),
            },
        }
    };
    let opt_str = |k: &str| opts.get(k).map(|v| v.to_string()).unwrap_or_default();
    for k in opts.keys() {
        if !["min", "max", "unit", "doc"].contains(&k.as_str()) {
            return err(format!(
                "param(\"{name}\"): unknown option `{k}`; accepted: min, max, unit, doc"
            ));
        }
    }
    let (min, max) = (opt_num("min")?, opt_num("max")?);
    let unit = opt_str("unit");
    let in_range = |v: f64| min.is_none_or(|m| v >= m) && max.is_none_or(|m| v <= m);
    let range_text = || match (min, max) {
        (Some(a), Some(b)) => format!("{a} to {b} {unit}"),
        (Some(a), None) => format!("at least {a} {unit}"),
        (None, Some(b)) => format!("at most {b} {unit}"),
        (None, None) => "any finite number".to_string(),
    };
    if !def.is_finite() || !in_range(def) {
        return err(format!(
            "param(\"{name}\"): default {def} is outside its own range, {}",
            range_text()
        ));
    }
    let mut b = h.borrow_mut();
    if b.params.iter().any(|p| p.name == name) {
        return err(format!("param(\"{name}\") is declared twice"));
    }
    // The same judgement as before the session (`ParamLiteral::refuse`),
    // now with the values the script computed.
    let declared = ParamLiteral {
        name: name.to_string(),
        pos: Position::NONE,
        whole: default.is_int(),
        min,
        max,
        unit: unit.clone(),
    };
    let (value, source) = match b.overrides.get(name) {
        Some(v) => match declared.refuse(*v) {
            Some(why) => return err(why),
            None => (*v, "--set"),
        },
        None => (def, "default"),
    };
    b.params.push(ProtocolParam {
        name: name.to_string(),
        value,
        default: def,
        source,
        unit: unit.clone(),
        min,
        max,
        doc: opt_str("doc"),
    });
    b.send(Command::Event(EventKind::ProtocolParam {
        name: name.to_string(),
        value,
        source,
    }));
    if default.is_int() && value.fract() == 0.0 {
        Ok(Dynamic::from(value as i64))
    } else {
        Ok(Dynamic::from(value))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math;

    /// A protocol's float functions and `**` give `crate::math`'s bits, in
    /// call and method form, for 2,048 arguments each (Rhai's own package,
    /// through the host's C library, differed in 1,844 of these 20,480
    /// results on the machine this was written on).
    #[test]
    fn scripts_compute_with_the_pinned_math() {
        let engine = sandboxed_engine(ScriptLimits::default());
        let xs: Vec<f64> = (0..2048)
            .map(|i| (f64::from(i) / 2048.0 - 0.5) * 3.0)
            .collect();
        let script = "let out = []; for x in xs { out.push([sin(x), x.cos(), tan(x), atan(x, 0.7), \
                      exp(x), ln(x + 2.0), log(x + 2.0), asin(x / 3.0), (x + 2.0) ** 0.3, 10 ** x]); } out";
        let mut scope = rhai::Scope::new();
        scope.push(
            "xs",
            xs.iter()
                .map(|&x| Dynamic::from(x))
                .collect::<rhai::Array>(),
        );
        let out: rhai::Array = engine.eval_with_scope(&mut scope, script).unwrap();
        let mut wrong = 0;
        for (x, row) in xs.iter().zip(out) {
            let row: Vec<f64> = row.into_typed_array().unwrap();
            let want = [
                math::sin(*x),
                math::cos(*x),
                math::tan(*x),
                math::atan2(*x, 0.7),
                math::exp(*x),
                math::ln(x + 2.0),
                math::log10(x + 2.0),
                math::asin(x / 3.0),
                math::powf(x + 2.0, 0.3),
                math::powf(10.0, *x),
            ];
            wrong += row
                .iter()
                .zip(want)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
        }
        assert_eq!(wrong, 0, "results not bit for bit crate::math's");
        let mut a: f64 = engine.eval("let a = 2.0; a **= 0.5; a").unwrap();
        assert_eq!(a.to_bits(), math::powf(2.0, 0.5).to_bits());
        a = engine.eval("log(8.0, 2.0)").unwrap();
        assert_eq!(a.to_bits(), (math::ln(8.0) / math::ln(2.0)).to_bits());
    }
}
