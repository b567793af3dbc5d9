//! The script host: the state every registered script function shares —
//! the backend that reaches the control loop, the newest snapshot, the
//! session's devices and envelopes, the stop flags and the text budget —
//! and the checks a script's request passes before it becomes a command.

use std::cell::Cell;
use std::collections::{BTreeMap, HashMap};
use std::rc::Rc;
use std::sync::atomic::Ordering;

use rhai::{Dynamic, EvalAltResult, ImmutableString, Position, AST};

use super::{
    err, number, Backend, ControlLost, DeviceHandle, ExternalStop, Halt, ProtocolParam, RResult,
    ScriptLimits, MAX_TEXT_EVENT, MAX_TEXT_SESSION,
};
use crate::capacity::MAX_ARGS;
use crate::control::{Command, Snapshot};
use crate::device::DeviceKind;
use crate::envelope::Envelope;
use crate::event::{EventKind, LimitRequest, ModeChange, Origin, ParamChange, PrimitiveStart};
use crate::supervisor::StopCause;

/// State shared by every registered script function.
pub struct Host<B: Backend> {
    backend: B,
    pub(super) snap: Snapshot,
    pub(super) devices: Vec<(String, &'static dyn DeviceKind)>,
    pub(super) envelopes: Vec<Envelope>,
    pub(super) seq: u64,
    pub(super) period: f64,
    pub(super) external_stop: ExternalStop,
    pub(super) ops: Rc<Cell<u64>>,
    pub(super) ops_mark: Rc<Cell<u64>>,
    pub(super) overrides: BTreeMap<String, f64>,
    /// Parameters declared so far.
    pub params: Vec<ProtocolParam>,
    /// Why the script was halted, if it was.
    pub halt: Option<Halt>,
    pub(super) limits: ScriptLimits,
    /// Conditions evaluated natively, by closure name (see [`crate::condition`]).
    pub(super) conditions: HashMap<String, crate::condition::Compiled>,
    /// Bytes of text the script has recorded so far (`log`, `mark`, `print`).
    pub(super) text_bytes: usize,
    /// How many `wait_until` conditions are being evaluated by Rhai now:
    /// inside one, nothing may block or move (a condition is a test).
    pub(super) in_condition: u32,
}

impl<B: Backend> crate::condition::Resolver for Host<B> {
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

impl<B: Backend> Host<B> {
    /// A host over `backend` for the session's devices.
    pub fn new(
        mut backend: B,
        devices: Vec<(String, &'static dyn DeviceKind)>,
        period: f64,
        external_stop: ExternalStop,
        overrides: BTreeMap<String, f64>,
        limits: ScriptLimits,
    ) -> Host<B> {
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
    pub(super) fn advance(&mut self) -> Result<(), ControlLost> {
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
    pub fn into_backend(self) -> B {
        self.backend
    }

    /// The newest state.
    pub fn snapshot(&self) -> &Snapshot {
        &self.snap
    }

    /// Let session time pass until the control loop reports the session safe
    /// (after a stop), for at most `max_s` seconds — and, once safe, while a
    /// device is being lowered to its rest (its park ends by its own bound).
    pub fn settle(&mut self, max_s: f64) -> Result<(), ControlLost> {
        let t_end = self.snap.t + max_s;
        while (!self.snap.all_safe && self.snap.t < t_end) || self.snap.parking {
            self.advance()?;
        }
        Ok(())
    }

    pub(super) fn terminated(&self, why: &str) -> Box<EvalAltResult> {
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
    pub(super) fn check_stop(&mut self) -> RResult<()> {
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
    pub(super) fn not_in_condition(&self, what: &str) -> RResult<()> {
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
    pub(super) fn text_budget(&mut self, what: &str, text: &str) -> RResult<()> {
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

    pub(super) fn step(&mut self) -> RResult<()> {
        self.not_in_condition("a blocking call")?;
        self.check_stop()?;
        if let Err(e) = self.advance() {
            return Err(self.terminated(&e.0));
        }
        self.ops_mark.set(self.ops.get());
        self.check_stop()
    }

    pub(super) fn device_name(&self, h: DeviceHandle) -> &str {
        &self.devices[h.index].0
    }

    pub(super) fn kind(&self, h: DeviceHandle) -> &'static dyn DeviceKind {
        self.devices[h.index].1
    }

    pub(super) fn get_prop(&self, h: DeviceHandle, prop: &str) -> RResult<Dynamic> {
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

    pub(super) fn set_prop(&mut self, h: DeviceHandle, prop: &str, value: Dynamic) -> RResult<()> {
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
            self.send_applied(Command::SetMode(ModeChange {
                device: h.index,
                mode,
                by: Origin::Script,
            }));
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
            self.send_applied(Command::SetParam(ParamChange {
                device: h.index,
                param: i,
                value: v,
                by: Origin::Script,
            }));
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

    pub(super) fn limit(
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
        let refused = |why: String| {
            err(format!(
                "{name}.limit(\"{channel}\", {lo}, {hi}) refused: {why}"
            ))
        };
        // The window that would be in force is checked before it is: it
        // must hold the device's safe state and where the device is
        // measured now, or the protective stop would breach it at once, or
        // have to move the device into it.
        let mut narrowed = self.envelopes[h.index];
        let (min, max) = match narrowed.narrow(li, lo, hi) {
            Ok(w) => w,
            Err(e) => return refused(e.to_string()),
        };
        if let Some(why) = spec.window_excludes_safe_state(li, min, max) {
            return refused(why);
        }
        // Where the device is can only be judged once it was measured: before
        // the loop's first tick (a dry-run's script before its first
        // blocking call) the snapshot holds no measurement, and the
        // supervisor judges the first one against the window in force.
        let measured = self.snap.tick > 0;
        if let Some(ch) = spec.channel_index(channel).filter(|_| measured) {
            let now = self.snap.devices[h.index].telemetry[ch];
            if !(min..=max).contains(&now) {
                let (_, unit, decimals) = spec.telemetry_column(ch);
                return refused(format!(
                    "{name}.{channel} is {now:.prec$} {unit} now, outside the window {min} .. {max} {unit}; a protective stop holds a device where it is measured, so a window must contain it: bring the device into the window first, then narrow",
                    prec = decimals as usize
                ));
            }
        }
        self.envelopes[h.index] = narrowed;
        self.send_applied(Command::Limit(LimitRequest {
            device: h.index,
            limit: li,
            requested: (lo, hi),
            by: Origin::Script,
        }));
        Ok(())
    }

    /// Run a motion primitive to its end. Returns its tracking error (the
    /// largest |reference − measured| of its tracked channels at its end,
    /// also recorded), or `()` for a primitive that tracks nothing.
    pub(super) fn primitive(
        &mut self,
        h: DeviceHandle,
        name: &str,
        args: &[Dynamic],
    ) -> RResult<Dynamic> {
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
        let seq = self.send(Command::Primitive(PrimitiveStart {
            device: h.index,
            primitive: pi,
            args: a,
            n,
        }));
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

impl<B: Backend> Host<B> {
    /// The tracking error of primitive `pi` of device `h` now, recorded.
    pub(super) fn motion_end(&mut self, h: DeviceHandle, pi: usize) -> Dynamic {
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

pub(super) fn telemetry_names(spec: &crate::spec::DeviceSpec) -> String {
    (0..spec.telemetry_len())
        .map(|i| spec.telemetry_column(i).0)
        .collect::<Vec<_>>()
        .join(", ")
}
