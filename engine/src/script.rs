//! The script host (contracts 5 and 6): runs a protocol written in Rhai on
//! its own thread, against the script API of DESIGN.md, in a sandbox.
//!
//! The script never runs inside a control tick. Between blocking calls it
//! runs in zero session time; a blocking call (`wait`, `wait_until`, motion
//! primitives) steps session time one script period (10 ms by default) at a
//! time through a [`Backend`], checking the stop flags every period. Property
//! reads come from the latest [`Snapshot`]; writes become [`Command`]s.
//!
//! Sandbox: no modules or file access (dummy resolver), no `eval`, no wall
//! clock (`no_time`), strict variables, bounded call depth, expression depth,
//! string, array and map sizes, and a bounded number of operations between two
//! blocking calls, so an endless loop ends in a protective stop.

use std::any::TypeId;
use std::cell::{Cell, RefCell};
use std::collections::{BTreeMap, HashMap};
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use rhai::{
    Dynamic, Engine, EvalAltResult, FnPtr, ImmutableString, Map, NativeCallContext, Position, AST,
};

use crate::capacity::MAX_ARGS;
use crate::control::{Command, Snapshot};
use crate::device::{Activity, DeviceKind};
use crate::envelope::Envelope;
use crate::record::{EventKind, Origin};
use crate::supervisor::StopCause;

/// Sandbox limits of a script.
#[derive(Debug, Clone, Copy)]
pub struct ScriptLimits {
    /// Operations allowed between two blocking calls.
    pub max_ops_between_waits: u64,
    /// Function call depth.
    pub max_call_levels: usize,
    /// Expression nesting depth (global, inside functions).
    pub max_expr_depth: (usize, usize),
    /// Longest string, bytes.
    pub max_string: usize,
    /// Longest array.
    pub max_array: usize,
    /// Largest map.
    pub max_map: usize,
}

impl Default for ScriptLimits {
    fn default() -> Self {
        ScriptLimits {
            max_ops_between_waits: 2_000_000,
            max_call_levels: 48,
            max_expr_depth: (64, 48),
            max_string: 64 * 1024,
            max_array: 100_000,
            max_map: 10_000,
        }
    }
}

/// The longest text one `log`, `mark` or `print` may record, bytes.
pub const MAX_TEXT_EVENT: usize = 4 * 1024;
/// The most text a session's script may record in all, bytes: the event
/// log stays readable and the disk is never filled by a loop of marks.
pub const MAX_TEXT_SESSION: usize = 1024 * 1024;

/// Stack for the script thread: ample for `max_call_levels`.
pub const SCRIPT_STACK_BYTES: usize = 256 * 1024 * 1024;

/// The control loop is out of reach (its thread stopped responding): the
/// script cannot go on. Says what was lost.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct ControlLost(pub String);

/// How the script side reaches the control loop.
pub trait Backend {
    /// Hand a request over (virtual time: applied at once).
    fn send(&mut self, seq: u64, cmd: Command);
    /// Let one script period of session time pass and write the new state to `out`.
    fn step(&mut self, period: f64, out: &mut Snapshot) -> Result<(), ControlLost>;
    /// The newest state without letting time pass.
    fn refresh(&mut self) -> Snapshot;
    /// The backend itself, to take back what it owns at the end of a session.
    fn into_any(self: Box<Self>) -> Box<dyn std::any::Any>;
}

/// Why a script stopped before its end.
#[derive(Debug, Clone, PartialEq)]
pub enum Halt {
    /// The session is stopping (supervisor, operator, signal, time limit).
    Stopping(StopCause),
    /// `abort(reason)`.
    Aborted(String),
    /// A sandbox limit.
    Limit(String),
    /// The control side is gone.
    ControlLost(String),
}

/// A handle to one of the session's devices, as scripts see it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceHandle {
    index: usize,
}

/// A protocol parameter declared with `param()`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ProtocolParam {
    /// Name.
    pub name: String,
    /// Value used in this session.
    pub value: f64,
    /// Declared default.
    pub default: f64,
    /// `default` or `--set`.
    pub source: &'static str,
    /// Unit, if declared.
    pub unit: String,
    /// Accepted minimum, if declared.
    pub min: Option<f64>,
    /// Accepted maximum, if declared.
    pub max: Option<f64>,
    /// Description, if declared.
    pub doc: String,
}

/// A stop requested from outside the script — the operator or a signal:
/// the flag every blocking call and `on_progress` read, and why it was set.
#[derive(Clone)]
pub struct ExternalStop {
    /// Set when the stop is requested.
    pub flag: Arc<AtomicBool>,
    /// The cause of the request (read once the flag is set).
    pub cause: Arc<dyn Fn() -> StopCause + Send + Sync>,
}

/// State shared by every registered script function.
pub struct Host {
    backend: Box<dyn Backend>,
    snap: Snapshot,
    devices: Vec<(String, &'static dyn DeviceKind)>,
    envelopes: Vec<Envelope>,
    seq: u64,
    period: f64,
    external_stop: ExternalStop,
    ops: Rc<Cell<u64>>,
    ops_mark: Rc<Cell<u64>>,
    overrides: BTreeMap<String, f64>,
    /// Parameters declared so far.
    pub params: Vec<ProtocolParam>,
    /// Why the script was halted, if it was.
    pub halt: Option<Halt>,
    limits: ScriptLimits,
    /// Conditions evaluated natively, by closure name (see [`crate::condition`]).
    conditions: HashMap<String, crate::condition::Compiled>,
    /// Bytes of text the script has recorded so far (`log`, `mark`, `print`).
    text_bytes: usize,
    /// How many `wait_until` conditions are being evaluated by Rhai now:
    /// inside one, nothing may block or move (a condition is a test).
    in_condition: u32,
}

impl crate::condition::Resolver for Host {
    fn number(&self, value: &Dynamic, prop: &str) -> Option<crate::condition::Source> {
        use crate::condition::Source;
        let h = *value.read_lock::<DeviceHandle>()?;
        let spec = self.devices.get(h.index)?.1.spec();
        let device = h.index;
        match spec.channel_index(prop) {
            Some(channel) => Some(Source::Telemetry { device, channel }),
            None => spec
                .param_index(prop)
                .map(|param| Source::Param { device, param }),
        }
    }

    fn stopped(&self, value: &Dynamic, prop: &str) -> Option<usize> {
        let h = *value.read_lock::<DeviceHandle>()?;
        (prop == "stopped" && h.index < self.devices.len()).then_some(h.index)
    }
}

type RResult<T> = Result<T, Box<EvalAltResult>>;

fn err<T>(msg: impl Into<String>) -> RResult<T> {
    Err(Box::new(EvalAltResult::ErrorRuntime(
        Dynamic::from(msg.into()),
        Position::NONE,
    )))
}

fn number(v: &Dynamic) -> Option<f64> {
    if let Some(f) = v.clone().try_cast::<f64>() {
        Some(f)
    } else {
        v.as_int().ok().map(|i| i as f64)
    }
}

impl Host {
    /// A host over `backend` for the session's devices.
    pub fn new(
        mut backend: Box<dyn Backend>,
        devices: Vec<(String, &'static dyn DeviceKind)>,
        period: f64,
        external_stop: ExternalStop,
        overrides: BTreeMap<String, f64>,
        limits: ScriptLimits,
    ) -> Host {
        let snap = backend.refresh();
        let envelopes = (0..devices.len())
            .map(|i| snap.devices[i].envelope)
            .collect();
        Host {
            backend,
            snap,
            devices,
            envelopes,
            seq: 0,
            period,
            external_stop,
            ops: Rc::new(Cell::new(0)),
            ops_mark: Rc::new(Cell::new(0)),
            overrides,
            params: Vec::new(),
            halt: None,
            limits,
            conditions: HashMap::new(),
            in_condition: 0,
            text_bytes: 0,
        }
    }

    /// Send a request to the control loop.
    pub fn send(&mut self, cmd: Command) -> u64 {
        self.seq += 1;
        self.backend.send(self.seq, cmd);
        self.snap = self.backend.refresh();
        self.seq
    }

    /// Send a state change and wait until the control loop has applied it, so
    /// that the script reads its own writes (in virtual time this is immediate;
    /// in real time it takes at most one script period).
    pub fn send_applied(&mut self, cmd: Command) -> u64 {
        let seq = self.send(cmd);
        while self.snap.applied_seq < seq && self.advance().is_ok() {}
        seq
    }

    /// Let one script period pass and take the new state. A lost control loop
    /// is recorded as the halt reason and returned.
    fn advance(&mut self) -> Result<(), ControlLost> {
        match self.backend.step(self.period, &mut self.snap) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.halt = Some(Halt::ControlLost(e.0.clone()));
                Err(e)
            }
        }
    }

    /// Compile the script's conditions of the common shape (once, before it runs).
    pub fn compile_conditions(&mut self, ast: &AST) {
        self.conditions = crate::condition::compile_all(ast);
    }

    /// Give the backend back at the end of a session.
    pub fn into_backend(self) -> Box<dyn std::any::Any> {
        self.backend.into_any()
    }

    /// The newest state.
    pub fn snapshot(&self) -> &Snapshot {
        &self.snap
    }

    /// Let session time pass until the control loop reports the session safe
    /// (after a stop), for at most `max_s` seconds.
    pub fn settle(&mut self, max_s: f64) -> Result<(), ControlLost> {
        let t_end = self.snap.t + max_s;
        while !self.snap.all_safe && self.snap.t < t_end {
            self.advance()?;
        }
        Ok(())
    }

    fn terminated(&self, why: &str) -> Box<EvalAltResult> {
        Box::new(EvalAltResult::ErrorTerminated(
            Dynamic::from(why.to_string()),
            Position::NONE,
        ))
    }

    /// The cause of a stop requested from outside, if one was.
    pub fn external_request(&self) -> Option<StopCause> {
        self.external_stop
            .flag
            .load(Ordering::SeqCst)
            .then(|| (self.external_stop.cause)())
    }

    /// Check every stop flag; Err terminates the script (uncatchable).
    fn check_stop(&mut self) -> RResult<()> {
        if let Some(h) = &self.halt {
            let why = match h {
                Halt::Stopping(_) => "the session is stopping",
                Halt::Aborted(_) => "the protocol aborted",
                Halt::Limit(_) => "a sandbox limit was exceeded",
                Halt::ControlLost(_) => "the control loop is gone",
            };
            return Err(self.terminated(why));
        }
        if let Some(c) = self.snap.stop {
            self.halt = Some(Halt::Stopping(c));
            return Err(self.terminated("the session is stopping"));
        }
        if self.external_stop.flag.load(Ordering::SeqCst) {
            // The control side latches the stop with the request's cause; the
            // newest state may not show it yet, the request itself says why.
            let snap = self.backend.refresh();
            self.snap = snap;
            let c = snap.stop.unwrap_or_else(|| (self.external_stop.cause)());
            self.halt = Some(Halt::Stopping(c));
            return Err(self.terminated("the session is stopping"));
        }
        Ok(())
    }

    /// Let one script period pass.
    /// Refuse `what` inside a `wait_until` condition: a condition tests
    /// the state at one instant; it must not let time pass or move a device.
    fn not_in_condition(&self, what: &str) -> RResult<()> {
        if self.in_condition > 0 {
            return err(format!(
                "{what} cannot be called inside a wait_until condition: a condition only tests the state (no wait, wait_until or motion)"
            ));
        }
        Ok(())
    }

    /// Count `text` of `what` (`log`, `mark`, `print`) against the text
    /// budget: a text longer than [`MAX_TEXT_EVENT`], or one past
    /// [`MAX_TEXT_SESSION`] in all, ends the script as a sandbox limit.
    fn text_budget(&mut self, what: &str, text: &str) -> RResult<()> {
        let why = if text.len() > MAX_TEXT_EVENT {
            format!(
                "{what}: {} bytes of text, more than the {MAX_TEXT_EVENT} one event may record",
                text.len()
            )
        } else if self.text_bytes + text.len() > MAX_TEXT_SESSION {
            format!(
                "{what}: the script has recorded {MAX_TEXT_SESSION} bytes of text, all a session may record"
            )
        } else {
            self.text_bytes += text.len();
            return Ok(());
        };
        self.halt = Some(Halt::Limit(why.clone()));
        Err(self.terminated(&why))
    }

    fn step(&mut self) -> RResult<()> {
        self.not_in_condition("a blocking call")?;
        self.check_stop()?;
        if let Err(e) = self.advance() {
            return Err(self.terminated(&e.0));
        }
        self.ops_mark.set(self.ops.get());
        self.check_stop()
    }

    fn device_name(&self, h: DeviceHandle) -> &str {
        &self.devices[h.index].0
    }

    fn kind(&self, h: DeviceHandle) -> &'static dyn DeviceKind {
        self.devices[h.index].1
    }

    fn get_prop(&self, h: DeviceHandle, prop: &str) -> RResult<Dynamic> {
        let spec = self.kind(h).spec();
        let d = &self.snap.devices[h.index];
        if prop == "mode" {
            return Ok(Dynamic::from(spec.modes[d.mode].name.to_string()));
        }
        if prop == "stopped" {
            return Ok(Dynamic::from(d.stop.is_some()));
        }
        if let Some(i) = spec.channel_index(prop) {
            return Ok(Dynamic::from(d.telemetry[i]));
        }
        if let Some(i) = spec.param_index(prop) {
            return Ok(Dynamic::from(d.params[i]));
        }
        err(format!(
            "{} has no telemetry channel or parameter `{prop}`. Channels: {}. Parameters: {}. Also: mode, stopped",
            self.device_name(h),
            telemetry_names(spec),
            crate::spec::DeviceSpec::names(spec.params, |p| p.name),
        ))
    }

    fn set_prop(&mut self, h: DeviceHandle, prop: &str, value: Dynamic) -> RResult<()> {
        self.check_stop()?;
        let kind = self.kind(h);
        let spec = kind.spec();
        let name = self.device_name(h).to_string();
        if prop == "mode" {
            let Some(m) = value.clone().try_cast::<ImmutableString>() else {
                return err(format!(
                    "{name}.mode must be a string, got {}; modes: {}",
                    value.type_name(),
                    crate::spec::DeviceSpec::names(spec.modes, |m| m.name)
                ));
            };
            let Some(mode) = spec.mode_index(&m) else {
                return err(format!(
                    "{name} has no mode \"{m}\"; modes: {}",
                    crate::spec::DeviceSpec::names(spec.modes, |m| m.name)
                ));
            };
            let tel = self.snap.devices[h.index].telemetry;
            if let Err(e) = kind.check_mode(mode, &tel) {
                return err(format!("{name}.mode = \"{m}\" refused: {e}"));
            }
            self.send_applied(Command::SetMode {
                device: h.index,
                mode,
                by: Origin::Script,
            });
            return Ok(());
        }
        if let Some(i) = spec.param_index(prop) {
            let p = &spec.params[i];
            let Some(v) = number(&value) else {
                return err(format!(
                    "{name}.{prop} must be a number ({}), got {}",
                    p.unit,
                    value.type_name()
                ));
            };
            if !v.is_finite() || v < p.min || v > p.max {
                return err(format!(
                    "{name}.{prop} = {v} is out of range: accepts {} to {} {}",
                    p.min, p.max, p.unit
                ));
            }
            self.send_applied(Command::SetParam {
                device: h.index,
                param: i,
                value: v,
                by: Origin::Script,
            });
            return Ok(());
        }
        if spec.channel_index(prop).is_some() || prop == "stopped" {
            return err(format!(
                "{name}.{prop} is read-only (telemetry); parameters: {}",
                crate::spec::DeviceSpec::names(spec.params, |p| p.name)
            ));
        }
        err(format!(
            "{name} has no parameter `{prop}`; parameters: {}; and `mode`",
            crate::spec::DeviceSpec::names(spec.params, |p| p.name)
        ))
    }

    fn limit(
        &mut self,
        h: DeviceHandle,
        channel: &str,
        min: &Dynamic,
        max: &Dynamic,
    ) -> RResult<()> {
        self.check_stop()?;
        let spec = self.kind(h).spec();
        let name = self.device_name(h).to_string();
        let Some(li) = spec.limit_index(channel) else {
            return err(format!(
                "{name}.limit: `{channel}` has no limit; limits exist for: {}",
                crate::spec::DeviceSpec::names(spec.limits, |l| l.channel)
            ));
        };
        let (Some(lo), Some(hi)) = (number(min), number(max)) else {
            return err(format!(
                "{name}.limit(\"{channel}\", min, max): min and max must be numbers"
            ));
        };
        match self.envelopes[h.index].narrow(li, lo, hi) {
            Ok(_) => {}
            Err(e) => {
                return err(format!(
                    "{name}.limit(\"{channel}\", {lo}, {hi}) refused: {e}"
                ))
            }
        }
        self.send_applied(Command::Limit {
            device: h.index,
            limit: li,
            min: lo,
            max: hi,
            by: Origin::Script,
        });
        Ok(())
    }

    /// Run a motion primitive to its end. Returns its tracking error (the
    /// largest |reference − measured| of its tracked channels at its end,
    /// also recorded), or `()` for a primitive that tracks nothing.
    fn primitive(&mut self, h: DeviceHandle, name: &str, args: &[Dynamic]) -> RResult<Dynamic> {
        self.not_in_condition(name)?;
        self.check_stop()?;
        let kind = self.kind(h);
        let spec = kind.spec();
        let dev = self.device_name(h).to_string();
        let listing = || {
            spec.primitives
                .iter()
                .map(|p| format!("{}({})", p.name, p.args.join(", ")))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let Some(pi) = spec.primitive_index(name) else {
            return err(format!(
                "{dev} has no motion primitive {name}; it has: {}",
                listing()
            ));
        };
        let p = &spec.primitives[pi];
        if p.args.len() != args.len() {
            return err(format!(
                "{dev}.{name} takes {} arguments ({}), got {}",
                p.args.len(),
                p.args.join(", "),
                args.len()
            ));
        }
        let mut a = [0.0; MAX_ARGS];
        for (k, v) in args.iter().enumerate() {
            match number(v) {
                Some(x) if x.is_finite() => a[k] = x,
                Some(x) => {
                    return err(format!(
                        "{dev}.{name}: argument {} ({}) must be a finite number, got {x}",
                        k + 1,
                        p.args[k]
                    ))
                }
                None => {
                    return err(format!(
                        "{dev}.{name}: argument {} ({}) must be a number, got {}",
                        k + 1,
                        p.args[k],
                        v.type_name()
                    ))
                }
            }
        }
        let d = self.snap.devices[h.index];
        let mode = spec.modes[d.mode].name;
        if !p.modes.contains(&mode) {
            return err(format!(
                "{dev}.{name} needs mode {} (current mode: {mode})",
                p.modes.join(" or ")
            ));
        }
        let n = args.len();
        let notes = match kind.plan_primitive(
            pi,
            &mut a[..n],
            &d.params[..spec.params.len()],
            &d.telemetry,
            &self.envelopes[h.index],
        ) {
            Ok(n) => n,
            Err(e) => return err(format!("{dev}.{name} refused: {e}")),
        };
        for note in notes {
            self.send(Command::Event(EventKind::Clamped {
                device: h.index,
                what: note.what,
            }));
        }
        let seq = self.send(Command::Primitive {
            device: h.index,
            primitive: pi,
            args: a,
            n,
        });
        let expected = kind.primitive_duration(pi, &a[..n]);
        let t_end = self.snap.script_t + expected + 5.0;
        loop {
            let s = &self.snap;
            if s.applied_seq >= seq && !s.devices[h.index].busy {
                return Ok(self.motion_end(h, pi));
            }
            if s.script_t > t_end {
                return err(format!(
                    "{dev}.{name} did not complete within {:.1} s",
                    expected + 5.0
                ));
            }
            self.step()?;
        }
    }
}

impl Host {
    /// The tracking error of primitive `pi` of device `h` now, recorded.
    fn motion_end(&mut self, h: DeviceHandle, pi: usize) -> Dynamic {
        let spec = self.kind(h).spec();
        let p = &spec.primitives[pi];
        if p.tracking.is_empty() {
            return Dynamic::UNIT;
        }
        let tel = &self.snap.devices[h.index].telemetry;
        let error = p
            .tracking
            .iter()
            .filter_map(|(r, m)| {
                Some((tel[spec.channel_index(r)?] - tel[spec.channel_index(m)?]).abs())
            })
            .fold(0.0, f64::max);
        self.send(Command::Event(EventKind::MotionEnd {
            device: h.index,
            primitive: pi,
            error,
        }));
        Dynamic::from_float(error)
    }
}

fn telemetry_names(spec: &crate::spec::DeviceSpec) -> String {
    (0..spec.telemetry_len())
        .map(|i| spec.telemetry_column(i).0)
        .collect::<Vec<_>>()
        .join(", ")
}

/// What a static scan of the AST found: every `device("…")` and `param("…")`
/// with a literal name, so that unknown names are reported before any motion.
#[derive(Debug, Default, Clone)]
pub struct Scan {
    /// Device names with their positions.
    pub devices: Vec<(String, Position)>,
    /// Parameter names with their positions.
    pub params: Vec<(String, Position)>,
    /// What each literal `param()` call declares, where its arguments are
    /// constants: so that a `--set` is checked before any motion.
    pub param_literals: Vec<ParamLiteral>,
}

/// A `param(name, default, #{ min, max })` call's constant arguments.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamLiteral {
    /// The parameter's name.
    pub name: String,
    /// Where it is declared.
    pub pos: Position,
    /// The default is a whole number (the parameter takes whole numbers).
    pub whole: bool,
    /// `min`, when the options are constants.
    pub min: Option<f64>,
    /// `max`, when the options are constants.
    pub max: Option<f64>,
    /// `unit`, when the options are constants (else empty).
    pub unit: String,
}

impl ParamLiteral {
    /// Why `value` cannot be given to this parameter, if it cannot.
    pub fn refuse(&self, value: f64) -> Option<String> {
        let name = &self.name;
        if self.whole && value.fract() != 0.0 {
            return Some(format!(
                "--set {name}={value}: {name} takes whole numbers (its default is one)"
            ));
        }
        // A dimensionless "1" is not worth saying.
        let unit = if self.unit == "1" {
            ""
        } else {
            self.unit.as_str()
        };
        let range = match (self.min, self.max) {
            (Some(a), Some(b)) if value < a || value > b => format!("{a} to {b} {unit}"),
            (Some(a), None) if value < a => format!("at least {a} {unit}"),
            (None, Some(b)) if value > b => format!("at most {b} {unit}"),
            _ => return None,
        };
        Some(format!(
            "--set {name}={value} is out of range: {name} accepts {}",
            range.trim_end()
        ))
    }
}

/// Walk the AST for literal `device()` and `param()` calls.
pub fn scan(ast: &AST) -> Scan {
    use rhai::{ASTNode, Expr};
    let mut s = Scan::default();
    ast.walk(&mut |path: &[ASTNode]| {
        if let Some(ASTNode::Expr(Expr::FnCall(call, pos))) = path.last() {
            let target = match call.name.as_str() {
                "device" => Some(&mut s.devices),
                "param" => Some(&mut s.params),
                _ => None,
            };
            if let (Some(list), Some(Expr::StringConstant(name, _))) = (target, call.args.first()) {
                list.push((name.to_string(), *pos));
                if call.name.as_str() == "param" {
                    if let Some(lit) = param_literal(name, *pos, &call.args[1..]) {
                        s.param_literals.push(lit);
                    }
                }
            }
        }
        true
    });
    s
}

/// The constant arguments of a `param(name, default[, options])` call
/// (those after the name); none when the default is not a constant number.
fn param_literal(name: &str, pos: Position, args: &[rhai::Expr]) -> Option<ParamLiteral> {
    let default = args.first()?.get_literal_value(None)?;
    if !(default.is_int() || default.is_float()) {
        return None;
    }
    let opts = args
        .get(1)
        .and_then(|e| e.get_literal_value(None))
        .and_then(|d| d.try_cast::<Map>());
    let bound = |k: &str| opts.as_ref().and_then(|m| m.get(k)).and_then(number);
    Some(ParamLiteral {
        name: name.to_string(),
        pos,
        whole: default.is_int(),
        min: bound("min"),
        max: bound("max"),
        unit: opts
            .as_ref()
            .and_then(|m| m.get("unit"))
            .map(|u| u.to_string())
            .unwrap_or_default(),
    })
}

/// Build the sandboxed engine with the script API bound to `host`.
pub fn build_engine(host: Rc<RefCell<Host>>, kinds: &[&'static dyn DeviceKind]) -> Engine {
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
pub fn register_api(
    engine: &mut Engine,
    host: Rc<RefCell<Host>>,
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

fn declare_param(
    h: &Rc<RefCell<Host>>,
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

/// The innermost error of a chain of function-call errors.
pub fn innermost(e: &EvalAltResult) -> &EvalAltResult {
    match e {
        EvalAltResult::ErrorInFunctionCall(_, _, inner, _) => innermost(inner),
        other => other,
    }
}

/// Why the script ended with `e`, if a stop ended it rather than an error of
/// its own: the halt the host recorded, else the stop the control loop
/// latched, else a stop requested from outside (which the loop may not have
/// latched yet — `on_progress` terminates the script on the request alone).
pub fn halt_of(h: &Host, e: &EvalAltResult) -> Option<Halt> {
    if !matches!(innermost(e), EvalAltResult::ErrorTerminated(..)) {
        return None;
    }
    if let Some(halt) = &h.halt {
        return Some(halt.clone());
    }
    h.snap
        .stop
        .or_else(|| h.external_request())
        .map(Halt::Stopping)
}

/// The best source position for an error: the innermost known one.
pub fn error_position(e: &EvalAltResult) -> Position {
    match e {
        EvalAltResult::ErrorInFunctionCall(_, _, inner, pos) => {
            let p = error_position(inner);
            if p.is_none() {
                *pos
            } else {
                p
            }
        }
        other => other.position(),
    }
}

/// The message of an error without Rhai's position suffix.
pub fn error_message(e: &EvalAltResult) -> String {
    match innermost(e) {
        EvalAltResult::ErrorRuntime(v, _) => v.to_string(),
        EvalAltResult::ErrorTerminated(v, _) => v.to_string(),
        EvalAltResult::ErrorTooManyOperations(_) => "too many operations".into(),
        EvalAltResult::ErrorStackOverflow(_) => {
            "call depth limit reached (recursion too deep)".into()
        }
        other => {
            let mut s = other.to_string();
            if let Some(i) = s.rfind(" (line ") {
                s.truncate(i);
            }
            s
        }
    }
}
