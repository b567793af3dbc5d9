//! The script API (contract 6) bound to a [`Host`]: the sandboxed engine
//! every protocol is compiled with, and the functions, properties and
//! motion primitives a protocol calls, each a thin shell over the host.

use std::any::TypeId;
use std::cell::RefCell;
use std::rc::Rc;
use std::sync::atomic::Ordering;

use rhai::{
    Dynamic, Engine, EvalAltResult, FnPtr, ImmutableString, Map, NativeCallContext, Position,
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
    engine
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
        engine.register_fn("to_string", move |d: &mut DeviceHandle| -> String {
            let b = h.borrow();
            format!("device {} ({})", b.device_name(*d), b.kind(*d).spec().kind)
        });
    }

    // device(name)
    {
        let h = host.clone();
        engine.register_fn("device", move |name: &str| -> RResult<DeviceHandle> {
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
        engine.register_indexer_get(
            move |d: &mut DeviceHandle, prop: ImmutableString| -> RResult<Dynamic> {
                h.borrow().get_prop(*d, &prop)
            },
        );
        let h = host.clone();
        engine.register_indexer_set(
            move |d: &mut DeviceHandle, prop: ImmutableString, v: Dynamic| -> RResult<()> {
                h.borrow_mut().set_prop(*d, &prop, v)
            },
        );
        // The same properties as named getters and setters: Rhai finds a named
        // property by its hash at once, where the indexer is its fallback
        // after a failed lookup (a condition read 100 times a second pays
        // for that). The indexer stays for the error on an unknown name.
        let mut names: Vec<&'static str> = vec!["mode", "stopped"];
        for k in kinds {
            let spec = k.spec();
            names.extend(spec.channels.iter().map(|c| c.name));
            names.extend(spec.actuators.iter().map(|a| a.name));
            names.extend(spec.params.iter().map(|p| p.name));
        }
        names.sort_unstable();
        names.dedup();
        for name in names {
            let h = host.clone();
            engine.register_get(name, move |d: &mut DeviceHandle| -> RResult<Dynamic> {
                h.borrow().get_prop(*d, name)
            });
            let h = host.clone();
            engine.register_set(
                name,
                move |d: &mut DeviceHandle, v: Dynamic| -> RResult<()> {
                    h.borrow_mut().set_prop(*d, name, v)
                },
            );
        }
    }

    // limit(channel, min, max)
    {
        let h = host.clone();
        engine.register_fn(
            "limit",
            move |d: &mut DeviceHandle, ch: &str, lo: Dynamic, hi: Dynamic| -> RResult<()> {
                h.borrow_mut().limit(*d, ch, &lo, &hi)
            },
        );
    }

    // Motion primitives, one registration per (name, arity) across every kind.
    let mut seen: Vec<(&str, usize)> = Vec::new();
    for k in kinds {
        for p in k.spec().primitives {
            if seen.contains(&(p.name, p.args.len())) {
                continue;
            }
            seen.push((p.name, p.args.len()));
            let mut types = vec![TypeId::of::<DeviceHandle>()];
            types.extend(std::iter::repeat_n(TypeId::of::<Dynamic>(), p.args.len()));
            let h = host.clone();
            let name = p.name;
            engine.register_raw_fn(name, types, move |_ctx, args| -> RResult<Dynamic> {
                let d = *args[0].read_lock::<DeviceHandle>().ok_or_else(|| {
                    Box::new(EvalAltResult::ErrorRuntime(
                        "not a device".into(),
                        Position::NONE,
                    ))
                })?;
                let rest: Vec<Dynamic> = args[1..].iter().map(|a| (**a).clone()).collect();
                h.borrow_mut().primitive(d, name, &rest)
            });
        }
    }

    // param(name, default[, options])
    {
        let h = host.clone();
        let f = move |name: &str, default: Dynamic, opts: Map| -> RResult<Dynamic> {
            declare_param(&h, name, default, opts)
        };
        engine.register_fn("param", f);
        let h = host.clone();
        engine.register_fn(
            "param",
            move |name: &str, default: Dynamic| -> RResult<Dynamic> {
                declare_param(&h, name, default, Map::new())
            },
        );
    }

    // phase(name, body)
    {
        let h = host.clone();
        engine.register_fn(
            "phase",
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
        engine.register_fn("wait", move |secs: Dynamic| -> RResult<()> {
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
        engine.register_fn(
            "wait_until",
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
        engine.register_fn("fmt", |x: Dynamic, decimals: i64| -> RResult<String> {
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
        engine.register_fn("now", move || -> f64 { h.borrow().snap.script_t });
        let h = host.clone();
        engine.register_fn("log", move |msg: Dynamic| -> RResult<()> {
            let msg = msg.to_string();
            let mut b = h.borrow_mut();
            b.text_budget("log", &msg)?;
            b.send(Command::Event(EventKind::Log { msg }));
            Ok(())
        });
        let h = host.clone();
        engine.register_fn("mark", move |label: Dynamic| -> RResult<()> {
            let label = label.to_string();
            let mut b = h.borrow_mut();
            b.text_budget("mark", &label)?;
            b.send(Command::Event(EventKind::Mark { label }));
            Ok(())
        });
        let h = host.clone();
        engine.register_fn("activity", move |name: &str| -> RResult<()> {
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
        engine.register_fn("abort", move |reason: Dynamic| -> RResult<()> {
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
