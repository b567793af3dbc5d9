//! A session from start to end: validate the protocol before any motion,
//! build the devices, open the recording, run the script against the control
//! loop on the chosen clock, and end — whatever the way out — in a recorded
//! protective stop (SAFE-012) with an outcome.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::Arc;
use std::time::Duration;

use crossbeam::channel::{bounded, Receiver, Sender};
use rhai::{Engine, EvalAltResult, AST};
use serde_json::{json, Value};

use crate::clock::{ClockKind, RealtimeClock, RealtimeReport};
use crate::control::{Command, ControlLoop, DeviceEnd, Slot, Snapshot};
use crate::device::{DeviceKind, DeviceParts, Registry};
use crate::envelope::Envelope;
use crate::record::{
    self, Event, EventKind, Origin, RecordMsg, RecorderStats, RowPool, BLOCK_S, VIRTUAL_BLOCK_S,
};
use crate::report::{Outcome, Report, ReportInput};
use crate::script::{self, Backend, ControlLost, Halt, Host, ProtocolParam, ScriptLimits};
use crate::supervisor::StopCause;

use crate::error::SessionError;
use crate::prepare::{
    patient_envelope, patient_params, prepare_source, protocol_description, read_protocol,
    PatientNarrowing, Prepared, SessionOptions,
};

/// Value of the external stop cause meaning "operator pressed stop".
pub const EXTERNAL_OPERATOR: i32 = -1;
/// [`SessionControls::request_stop`]'s cause for a monitor that failed or
/// panicked (a lost thread, exit 8), not an operator's stop.
pub const EXTERNAL_MONITOR_LOST: i32 = -2;
/// No stop requested yet (the cause's initial value; signals are positive).
const NO_CAUSE: i32 = 0;

/// External controls of a running session (signals, the monitor).
#[derive(Debug, Clone)]
pub struct SessionControls {
    /// Set to request the protective stop.
    pub stop: Arc<AtomicBool>,
    /// Why: a signal number, [`EXTERNAL_OPERATOR`] or [`EXTERNAL_MONITOR_LOST`].
    pub cause: Arc<AtomicI32>,
    operator_tx: Sender<(u64, Command)>,
    operator_rx: Receiver<(u64, Command)>,
}

impl Default for SessionControls {
    fn default() -> Self {
        let (operator_tx, operator_rx) = bounded(256);
        SessionControls {
            stop: Arc::default(),
            cause: Arc::default(),
            operator_tx,
            operator_rx,
        }
    }
}

/// What a live view of a real-time session receives.
#[derive(Debug, Clone)]
pub struct Observer {
    /// Latest-value hand-off of snapshots (capacity 1: the control loop
    /// replaces what the reader has not taken, it never waits).
    pub snapshots: (Sender<Snapshot>, Receiver<Snapshot>),
    /// Every recorded event, as the recorder writes it (never blocks the
    /// recorder: a full channel drops the copy, the recording keeps it).
    pub events: Option<Sender<Event>>,
}

impl SessionControls {
    /// Hand an operator request (parameter step, pause) to the control loop
    /// of a real-time session; it is applied at the start of the next tick.
    /// Returns false if the request could not be queued.
    pub fn operator(&self, cmd: Command) -> bool {
        self.operator_tx.try_send((0, cmd)).is_ok()
    }

    /// Request the protective stop for `cause` (first request wins). The
    /// cause is stored before the flag is raised, so whoever sees the flag
    /// reads the cause that raised it.
    pub fn request_stop(&self, cause: i32) {
        let _ = self
            .cause
            .compare_exchange(NO_CAUSE, cause, Ordering::SeqCst, Ordering::SeqCst);
        self.stop.store(true, Ordering::SeqCst);
    }

    fn stop_cause(&self) -> StopCause {
        match self.cause.load(Ordering::SeqCst) {
            EXTERNAL_OPERATOR => StopCause::Operator,
            EXTERNAL_MONITOR_LOST => StopCause::MonitorLost,
            s => StopCause::Signal(s),
        }
    }

    /// The stop request as the script host sees it.
    fn external_stop(&self) -> script::ExternalStop {
        let controls = self.clone();
        script::ExternalStop {
            flag: self.stop.clone(),
            cause: Arc::new(move || controls.stop_cause()),
        }
    }
}

/// What a finished session gives back.
pub struct SessionResult {
    /// The report.
    pub report: Report,
    /// The recording directory (None when recorded to scratch).
    pub recording: Option<PathBuf>,
}

struct VirtualBackend {
    control: ControlLoop,
}

impl Backend for VirtualBackend {
    fn send(&mut self, seq: u64, cmd: Command) {
        self.control.apply(seq, cmd);
    }
    fn step(&mut self, period: f64, out: &mut Snapshot) -> Result<(), ControlLost> {
        let t = self.control.t() + period;
        self.control.run_until(t);
        self.control.snapshot_into(out);
        Ok(())
    }
    fn refresh(&mut self) -> Snapshot {
        self.control.snapshot()
    }
    fn into_any(self: Box<Self>) -> Box<dyn std::any::Any> {
        self
    }
}

struct RealtimeBackend {
    tx: Sender<(u64, Command)>,
    snaps: Receiver<Snapshot>,
    latest: Snapshot,
}

impl Backend for RealtimeBackend {
    fn send(&mut self, seq: u64, cmd: Command) {
        // A closed channel means the control thread is gone: the next step reports it.
        let _ = self.tx.send((seq, cmd));
    }
    fn step(&mut self, _period: f64, out: &mut Snapshot) -> Result<(), ControlLost> {
        match self.snaps.recv_timeout(Duration::from_secs(2)) {
            Ok(s) => {
                self.latest = s;
                while let Ok(s) = self.snaps.try_recv() {
                    self.latest = s;
                }
                *out = self.latest;
                Ok(())
            }
            Err(_) => Err(ControlLost("the control thread stopped responding".into())),
        }
    }
    fn refresh(&mut self) -> Snapshot {
        while let Ok(s) = self.snaps.try_recv() {
            self.latest = s;
        }
        self.latest
    }
    fn into_any(self: Box<Self>) -> Box<dyn std::any::Any> {
        self
    }
}

/// Publish `s` on a latest-value channel: replace what the reader has not taken.
fn publish(tx: &Sender<Snapshot>, rx: &Receiver<Snapshot>, s: Snapshot) {
    if tx.try_send(s).is_err() {
        let _ = rx.try_recv();
        let _ = tx.try_send(s);
    }
}

/// How the script ended.
enum ScriptEnd {
    Completed,
    Halted(Halt),
    Error {
        message: String,
        line: usize,
        column: usize,
        limit: bool,
    },
}

struct ScriptOutput {
    end: ScriptEnd,
    params: Vec<ProtocolParam>,
}

/// The protocol compiled on the script thread, with the engine that runs
/// it. The AST is not `Send`: each script thread compiles its own (the
/// source was already validated by `prepare`).
type Compiled = (Engine, Result<AST, rhai::ParseError>);

fn compile_protocol(source: &str, limits: ScriptLimits) -> Compiled {
    let engine = script::sandboxed_engine(limits);
    let ast = engine.compile(source);
    (engine, ast)
}

/// Run the script to its end on the current thread, then bring the session to
/// its safe state (the stop is sent here if nothing stopped it before).
fn run_script(
    (mut engine, ast): Compiled,
    host: Rc<RefCell<Host>>,
    kinds: &[&'static dyn DeviceKind],
    stop_settle_s: f64,
) -> ScriptOutput {
    script::register_api(&mut engine, host.clone(), kinds);
    let result: Result<(), Box<EvalAltResult>> = match ast {
        Ok(ast) => {
            host.borrow_mut().compile_conditions(&ast);
            engine.run_ast(&ast)
        }
        Err(e) => Err(e.into()),
    };
    drop(engine);
    let mut h = host.borrow_mut();
    let end = match result {
        Ok(()) => ScriptEnd::Completed,
        Err(e) => match script::halt_of(&h, &e) {
            Some(halt) => ScriptEnd::Halted(halt),
            None => {
                let pos = script::error_position(&e);
                let limit = matches!(
                    script::innermost(&e),
                    EvalAltResult::ErrorTerminated(..)
                        | EvalAltResult::ErrorStackOverflow(..)
                        | EvalAltResult::ErrorDataTooLarge(..)
                        | EvalAltResult::ErrorTooManyOperations(..)
                );
                ScriptEnd::Error {
                    message: script::error_message(&e),
                    line: pos.line().unwrap_or(0),
                    column: pos.position().unwrap_or(0),
                    limit,
                }
            }
        },
    };
    match &end {
        ScriptEnd::Completed => {
            h.send(Command::Stop(StopCause::Completed));
        }
        ScriptEnd::Error {
            message,
            line,
            column,
            limit,
        } => {
            h.send(Command::Event(EventKind::ScriptError {
                message: message.clone(),
                line: *line,
                column: *column,
            }));
            h.send(Command::Stop(if *limit {
                StopCause::ScriptLimit
            } else {
                StopCause::ScriptError
            }));
        }
        ScriptEnd::Halted(halt) => {
            // Already stopping; make sure of it (idempotent: the first cause
            // wins), with the halt's own cause if the loop has not latched one.
            let c = h.snapshot().stop.unwrap_or(match halt {
                Halt::Stopping(c) => *c,
                Halt::Aborted(_) => StopCause::ScriptAbort,
                Halt::Limit(_) => StopCause::ScriptLimit,
                Halt::ControlLost(_) => StopCause::ScriptLost,
            });
            h.send(Command::Stop(c));
        }
    }
    let _ = h.settle(stop_settle_s);
    ScriptOutput {
        end,
        params: h.params.clone(),
    }
}

/// What the virtual-time script thread receives once the session is set up.
struct VirtualStart {
    control: ControlLoop,
    controls: SessionControls,
    devices: Vec<(String, &'static dyn DeviceKind)>,
    period: f64,
    stop_flag: script::ExternalStop,
    overrides: BTreeMap<String, f64>,
    /// Time allowed after the script for every device to reach its safe state.
    settle_s: f64,
}

/// The virtual-time script thread's result: the script's end and the loop it stepped.
type VirtualEnd = Result<(ScriptOutput, Box<ExternalStopBackend>), String>;

/// Start the script thread of a virtual-time session: it compiles the
/// protocol, waits for the [`VirtualStart`] (none comes if the set-up
/// fails: it then ends), runs the script stepping the loop itself, and
/// completes the protective stop.
fn spawn_virtual_script(
    source: &str,
    kinds: &[&'static dyn DeviceKind],
    limits: ScriptLimits,
) -> std::io::Result<(Sender<VirtualStart>, std::thread::JoinHandle<VirtualEnd>)> {
    let (start_tx, start_rx) = bounded::<VirtualStart>(1);
    let source = source.to_string();
    let kinds = kinds.to_vec();
    let thread = std::thread::Builder::new()
        .name("thera-script".into())
        .stack_size(script::SCRIPT_STACK_BYTES)
        .spawn(move || {
            // A panic on this thread (a bug in a device's script-side checks
            // or in the loop it steps) must still end in a recorded
            // protective stop: catch it, stop every device and let the stop
            // complete in virtual time.
            let compiled = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                compile_protocol(&source, limits)
            }));
            let Ok(start) = start_rx.recv() else {
                return Err("the session was not set up".to_string());
            };
            let settle_s = start.settle_s;
            let backend = Box::new(ExternalStopBackend {
                inner: VirtualBackend {
                    control: start.control,
                },
                controls: start.controls,
            });
            let host = Rc::new(RefCell::new(Host::new(
                backend,
                start.devices,
                start.period,
                start.stop_flag,
                start.overrides,
                limits,
            )));
            let out = compiled.and_then(|compiled| {
                std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    run_script(compiled, host.clone(), &kinds, settle_s)
                }))
            });
            let Ok(host) = Rc::try_unwrap(host) else {
                return Err("the script host is still referenced".to_string());
            };
            let mut b = match host
                .into_inner()
                .into_backend()
                .downcast::<ExternalStopBackend>()
            {
                Ok(b) => b,
                Err(_) => return Err("the virtual session lost its backend".to_string()),
            };
            let out = match out {
                Ok(out) => out,
                Err(_) => {
                    let c = &mut b.inner.control;
                    let settled = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        c.latch_all(StopCause::ScriptLost);
                        while !c.stop_over(settle_s) {
                            c.tick();
                        }
                    }));
                    if settled.is_err() {
                        return Err(
                            "the simulated session failed and could not complete its stop"
                                .to_string(),
                        );
                    }
                    ScriptOutput {
                        end: ScriptEnd::Halted(Halt::ControlLost(
                            "the script thread panicked".into(),
                        )),
                        params: Vec::new(),
                    }
                }
            };
            // The last rows go to the recorder now, to be written while this
            // thread ends and the session is wound up.
            b.inner.control.flush_rows();
            Ok((out, b))
        })?;
    Ok((start_tx, thread))
}

/// Everything the control side hands back at the end.
struct ControlOutput {
    summaries: Vec<DeviceEnd>,
    stop: Option<StopCause>,
    t_end: f64,
    ticks: u64,
    dropped_rows: u64,
    dropped_events: u64,
    overruns: u64,
    worst_lateness_s: f64,
    realtime: Option<RealtimeReport>,
}

fn control_output(c: &ControlLoop) -> ControlOutput {
    let snap = c.snapshot();
    ControlOutput {
        summaries: c.slots().iter().map(Slot::end).collect(),
        stop: c.stop_cause(),
        t_end: snap.t,
        ticks: snap.tick,
        dropped_rows: c.stats().dropped_rows,
        dropped_events: c.stats().dropped_events,
        overruns: 0,
        worst_lateness_s: 0.0,
        realtime: None,
    }
}

/// Run a session. `observer` receives snapshots (real time) for a status line or monitor.
pub fn run_session(
    opts: &SessionOptions,
    registry: &dyn Registry,
    controls: &SessionControls,
    observer: Option<Observer>,
) -> Result<SessionResult, SessionError> {
    let source = read_protocol(opts)?;
    let kinds = registry.kinds();
    // In virtual time the script thread starts at once: it builds its engine
    // and compiles the protocol while the protocol is checked here and the
    // devices and the recording are set up, then receives the control loop.
    // Should any of that fail, it receives nothing and ends.
    let early_script = if opts.clock == ClockKind::Virtual {
        Some(
            spawn_virtual_script(&source, &kinds, opts.limits).map_err(|source| {
                SessionError::Io {
                    what: "cannot start the script thread".into(),
                    source,
                }
            })?,
        )
    } else {
        None
    };
    let prepared = prepare_source(opts, registry, source)?;
    // Time the session goes on recording after the stop, until every
    // device is measured at rest (the longest of their documented maxima).
    let settle_s = prepared
        .devices
        .iter()
        .map(|(_, k)| k.spec().stop.record_max_s())
        .fold(0.0, f64::max);

    // Devices and their envelopes (hardware ∩ patient).
    let mut slots = Vec::new();
    let mut device_manifest = Vec::new();
    for (i, (name, kind)) in prepared.devices.iter().enumerate() {
        let (env, applied) = patient_envelope(*kind, &opts.patient)?;
        let from_patient = patient_params(*kind, &opts.patient)?;
        let parts = registry
            .build_simulated(
                kind.spec().kind,
                &opts.patient,
                opts.seed.wrapping_add(i as u64),
            )
            .map_err(|source| SessionError::Device {
                device: name.clone(),
                source,
            })?;
        let spec = kind.spec();
        device_manifest.push(json!({
            "name": name,
            "kind": spec.kind,
            "simulated": parts.plant.is_simulated(),
            "control_rate_hz": opts.control_rate_hz,
            "envelope_at_start": spec.limits.iter().enumerate().map(|(k, l)| {
                let (lo, hi) = env.limit(k);
                json!({"channel": l.channel, "hardware": [l.hw_min, l.hw_max], "in_force": [lo, hi]})
            }).collect::<Vec<_>>(),
            "actuators": spec.actuators.iter().map(|a| json!({"name": a.name, "unit": a.unit, "max": a.max})).collect::<Vec<_>>(),
            "parameters_at_start": spec.params.iter().enumerate().map(|(k, p)| {
                let value = from_patient.iter().find(|(j, _)| *j == k).map_or(p.default, |(_, v)| *v);
                json!({"name": p.name, "unit": p.unit, "value": value})
            }).collect::<Vec<_>>(),
            "protective_stop": {"safe_state": spec.stop.doc, "bound_s": spec.stop.bound_s,
                "settle_s": spec.stop.settle_s,
                "rest": spec.stop.rest.iter().map(|r| json!({"channel": r.channel, "max": r.max})).collect::<Vec<_>>()},
        }));
        slots.push(DeviceSetup {
            name: name.clone(),
            kind: *kind,
            parts,
            envelope: env,
            narrowed: applied,
            params: from_patient,
        });
    }

    // The recording.
    let stem = opts
        .protocol_path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "protocol".into());
    let started = crate::clock::wall_clock_utc();
    let stamp: String = started
        .chars()
        .filter(|c| c.is_ascii_digit() || *c == 'T')
        .collect();
    let (root, scratch) = match &opts.out_root {
        Some(r) => (r.clone(), false),
        None => (
            std::env::temp_dir().join(format!("thera-check-{}", std::process::id())),
            true,
        ),
    };
    let dir =
        record::create_session_dir(&root, &stem, &stamp).map_err(|source| SessionError::Io {
            what: format!("cannot create a session directory under {}", root.display()),
            source,
        })?;
    let layout = prepared.layout();
    let telemetry_rate_hz = if opts.full_rate_telemetry {
        opts.control_rate_hz
    } else {
        opts.control_rate_hz.min(100.0)
    };
    let mut manifest = json!({
        "format": "thera-session/1",
        "thera_version": opts.version,
        "started_utc": started,
        "host": host_name(),
        "protocol": {
            "path": opts.protocol_path.display().to_string(),
            "name": stem,
            "description": protocol_description(&prepared.source),
            "sha256": crate::sha256::hex(prepared.source.as_bytes()),
            "source": prepared.source,
        },
        "patient": {
            "name": opts.patient.name,
            "description": opts.patient.description,
            "path": opts.patient.path.as_ref().map(|p| p.display().to_string()),
            "profile": opts.patient.table,
        },
        "seed": opts.seed,
        "clock": match opts.clock { ClockKind::Virtual => "virtual", ClockKind::Realtime => "realtime" },
        "telemetry_rate_hz": telemetry_rate_hz,
        "script_rate_hz": opts.script_rate_hz,
        "max_duration_s": opts.max_duration_s,
        "sets": opts.sets,
        "devices": device_manifest,
        "files": {"events": "events.jsonl", "telemetry": "telemetry.csv"},
        "outcome": {"code": "unfinished", "detail": "the session never closed its recording: the process was killed (e.g. kill -9) or crashed, and no protective stop was recorded"},
    });
    for (k, v) in &opts.manifest_extra {
        manifest[k] = v.clone();
    }
    record::write_manifest(&dir, &manifest).map_err(|source| SessionError::Io {
        what: format!("cannot write {}", dir.join("manifest.json").display()),
        source,
    })?;

    let realtime = opts.clock == ClockKind::Realtime;
    let (rec_tx, rec_rx) = bounded::<RecordMsg>(if realtime { 65_536 } else { 4096 });
    let telemetry_every = (opts.control_rate_hz / telemetry_rate_hz).round().max(1.0) as u64;
    // Real time: 16 s of telemetry in flight before rows are dropped.
    let pool = RowPool::new(
        layout.width(),
        RowPool::rows_within(
            opts.control_rate_hz / telemetry_every as f64,
            if realtime { BLOCK_S } else { VIRTUAL_BLOCK_S },
            layout.width(),
        ),
        if realtime { 64 } else { 8 },
    );
    let recycle = pool.recycler();
    let event_tap = observer.as_ref().and_then(|o| o.events.clone());
    let rec_dir = dir.clone();
    let rec_layout = layout.clone();
    // What was written comes back as soon as it is written; the thread then
    // forces the files to disk while the final manifest is drafted.
    let (written_tx, written_rx) = bounded::<RecorderStats>(1);
    let recorder = std::thread::Builder::new()
        .name("thera-recorder".into())
        .spawn(move || {
            let mut stats = RecorderStats::default();
            let written = record::record(
                &rec_dir,
                rec_layout,
                rec_rx,
                Some(recycle),
                event_tap,
                &mut stats,
            );
            let _ = written_tx.send(stats);
            written?.sync()
        })
        .map_err(|source| SessionError::Io {
            what: "cannot start the recorder thread".into(),
            source,
        })?;

    let ticks_per_script = (opts.control_rate_hz / opts.script_rate_hz)
        .round()
        .max(1.0) as u64;
    let mut loop_slots = Vec::new();
    let mut initial_events = Vec::new();
    for (i, setup) in slots.into_iter().enumerate() {
        for n in setup.narrowed {
            initial_events.push(EventKind::Limit {
                device: i,
                limit: n.limit,
                requested: n.requested,
                applied: n.applied,
                by: Origin::Patient,
            });
        }
        let parts = setup.parts;
        let mut slot = Slot::new(
            setup.name,
            setup.kind,
            parts.controller,
            parts.plant,
            setup.envelope,
        );
        for (param, value) in setup.params {
            let old = slot.set_param(param, value);
            initial_events.push(EventKind::Param {
                device: i,
                param,
                old,
                new: value,
                by: Origin::Patient,
            });
        }
        loop_slots.push(slot);
    }
    let mut control = ControlLoop::new(
        loop_slots,
        opts.control_rate_hz,
        telemetry_every,
        (rec_tx.clone(), pool),
        !realtime,
        opts.max_duration_s,
    );
    for e in initial_events {
        control.emit(e);
    }
    let period = 1.0 / opts.script_rate_hz;
    let overrides = opts.sets.clone();
    let limits = opts.limits;
    let devices = prepared.devices.clone();
    let stop_flag = controls.external_stop();
    let wall = crate::clock::Stopwatch::start();

    let (script_out, control_out) = if let Some((start, script)) = early_script {
        // The script thread panics only outside its guarded parts; if it is
        // gone, joining it says so.
        let _ = start.send(VirtualStart {
            control,
            controls: controls.clone(),
            devices,
            period,
            stop_flag,
            overrides,
            settle_s,
        });
        match script.join() {
            Ok(Ok((out, backend))) => {
                let c = &backend.inner.control;
                (out, control_output(c))
            }
            Ok(Err(e)) => return Err(SessionError::Setup(e)),
            Err(_) => {
                return Err(SessionError::Setup(
                    "the script thread panicked; the simulated session was stopped".into(),
                ))
            }
        }
    } else {
        run_realtime(
            opts,
            &prepared,
            control,
            &kinds,
            controls,
            observer,
            RealtimeScript {
                devices,
                period,
                overrides,
                limits,
                settle_s,
                ticks_per_script,
            },
        )?
    };

    // Outcome. A recorder that could not write (a full disk, a file size
    // limit) has stopped the session; whatever the stop, a recording that
    // could not be completed is the outcome, with the recorder's own error.
    let stop = control_out.stop.unwrap_or(StopCause::Completed);
    let mut outcome = Outcome::from_end(stop, &layout, &script_out_detail(&script_out.end));
    let _ = rec_tx.send(RecordMsg::Event(record::Event {
        t: control_out.t_end,
        kind: EventKind::SessionEnd {
            outcome: outcome.code.to_string(),
            detail: outcome.detail.clone(),
        },
    }));
    let _ = rec_tx.send(RecordMsg::Finish);
    drop(rec_tx);
    let recorder_error = |joined: std::thread::Result<std::io::Result<()>>| match joined {
        Ok(Err(source)) => format!("writing the recording in {}: {source}", dir.display()),
        Ok(Ok(())) => "the recorder ended without its account".to_string(),
        Err(_) => "the recorder thread panicked".to_string(),
    };
    let mut recorder = Some(recorder);
    let mut join_recorder = || recorder.take().map_or(Ok(Ok(())), |r| r.join());
    // The account of what was written comes first (also from a recorder
    // that failed, up to its failure), then whether it all reached the disk.
    let (stats, mut failed) = match written_rx.recv() {
        Ok(stats) => (stats, None),
        Err(_) => (
            RecorderStats::default(),
            Some(recorder_error(join_recorder())),
        ),
    };
    let fail = |outcome: &mut Outcome, why: &str| {
        *outcome = Outcome::from_end(StopCause::RecorderLost, &layout, why);
    };
    if let Some(why) = &failed {
        fail(&mut outcome, why);
    }

    manifest["outcome"] = serde_json::to_value(&outcome).unwrap_or(Value::Null);
    manifest["parameters"] = serde_json::to_value(&script_out.params).unwrap_or(Value::Null);
    manifest["stats"] = json!({
        "session_s": control_out.t_end,
        "ticks": control_out.ticks,
        "telemetry_rows": stats.rows,
        "events": stats.events,
        "dropped_rows": control_out.dropped_rows,
        "dropped_events": control_out.dropped_events,
        "deadline_overruns": control_out.overruns,
        "worst_lateness_s": control_out.worst_lateness_s,
    });
    if let Some(rt) = &control_out.realtime {
        manifest["realtime"] = serde_json::to_value(rt).unwrap_or(Value::Null);
    }
    manifest["finished_utc"] = json!(crate::clock::wall_clock_utc());
    if failed.is_none() {
        // The final manifest goes to disk while the recorder syncs its
        // files, and is put in force only once they are there.
        let draft = record::write_manifest_draft(&dir, &manifest);
        match join_recorder() {
            Ok(Ok(())) => {}
            other => {
                let why = recorder_error(other);
                fail(&mut outcome, &why);
                failed = Some(why);
                manifest["outcome"] = serde_json::to_value(&outcome).unwrap_or(Value::Null);
            }
        }
        if failed.is_none() {
            if let Err(e) = draft.and_then(|()| record::commit_manifest(&dir)) {
                let why = format!("cannot write {}: {e}", dir.join("manifest.json").display());
                fail(&mut outcome, &why);
                failed = Some(why);
                manifest["outcome"] = serde_json::to_value(&outcome).unwrap_or(Value::Null);
            }
        }
    }
    if failed.is_some() {
        // Wherever it can still be written: the manifest says why the
        // recording ends where it does (a full disk may refuse this too,
        // which the outcome then says as well).
        if let Err(e) = record::write_manifest(&dir, &manifest) {
            outcome.detail = format!(
                "{}; the manifest could not be updated either ({e})",
                outcome.detail
            );
        }
    }

    let report = Report::build(ReportInput {
        opts,
        prepared: &prepared,
        layout: &layout,
        events: &stats.event_log,
        devices: control_out.summaries,
        parameters: script_out.params,
        outcome,
        duration_s: control_out.t_end,
        wall_s: wall.elapsed_s(),
        recording: if scratch { None } else { Some(dir.clone()) },
    });
    if scratch {
        let _ = std::fs::remove_dir_all(&root);
    }
    Ok(SessionResult {
        report,
        recording: if scratch { None } else { Some(dir) },
    })
}

fn script_out_detail(end: &ScriptEnd) -> String {
    match end {
        ScriptEnd::Completed => String::new(),
        ScriptEnd::Halted(Halt::Aborted(r)) => r.clone(),
        ScriptEnd::Halted(Halt::Limit(r)) | ScriptEnd::Halted(Halt::ControlLost(r)) => r.clone(),
        ScriptEnd::Halted(Halt::Stopping(_)) => String::new(),
        ScriptEnd::Error {
            message,
            line,
            column,
            ..
        } => format!("{line}:{column}: {message}"),
    }
}

/// A virtual backend that also honours the external stop (Ctrl-C during a dry-run).
struct ExternalStopBackend {
    inner: VirtualBackend,
    controls: SessionControls,
}

impl ExternalStopBackend {
    fn check(&mut self) {
        if self.controls.stop.load(Ordering::SeqCst) && self.inner.control.stop_cause().is_none() {
            let c = self.controls.stop_cause();
            self.inner.control.latch_all(c);
        }
    }
}

impl Backend for ExternalStopBackend {
    fn send(&mut self, seq: u64, cmd: Command) {
        self.inner.send(seq, cmd)
    }
    fn step(&mut self, period: f64, out: &mut Snapshot) -> Result<(), ControlLost> {
        self.check();
        self.inner.step(period, out)
    }
    fn refresh(&mut self) -> Snapshot {
        self.check();
        self.inner.refresh()
    }
    fn into_any(self: Box<Self>) -> Box<dyn std::any::Any> {
        self
    }
}

/// One device as the session sets it up, before its slot in the loop.
struct DeviceSetup {
    /// Its name in the protocol.
    name: String,
    kind: &'static dyn DeviceKind,
    parts: DeviceParts,
    /// The envelope at the start: the hardware's, narrowed by the patient.
    envelope: Envelope,
    /// The limits the patient profile narrowed (recorded as events).
    narrowed: Vec<PatientNarrowing>,
    /// Parameters the patient profile sets: (index, value).
    params: Vec<(usize, f64)>,
}

/// What the real-time script thread needs besides the session itself.
struct RealtimeScript {
    /// The session's devices, by name, in slot order.
    devices: Vec<(String, &'static dyn DeviceKind)>,
    /// Script period, s of session time.
    period: f64,
    /// `--set` values, by parameter name.
    overrides: BTreeMap<String, f64>,
    /// The sandbox's limits.
    limits: ScriptLimits,
    /// Time allowed after the script for every device to reach its safe state.
    settle_s: f64,
    /// Control ticks per script period (a snapshot is published every so many).
    ticks_per_script: u64,
}

fn run_realtime(
    opts: &SessionOptions,
    prepared: &Prepared,
    mut control: ControlLoop,
    kinds: &[&'static dyn DeviceKind],
    controls: &SessionControls,
    observer: Option<Observer>,
    script: RealtimeScript,
) -> Result<(ScriptOutput, ControlOutput), SessionError> {
    let RealtimeScript {
        devices,
        period,
        overrides,
        limits,
        settle_s,
        ticks_per_script,
    } = script;
    let (cmd_tx, cmd_rx) = bounded::<(u64, Command)>(1024);
    let (snap_tx, snap_rx) = bounded::<Snapshot>(1);
    let snap_rx_ctl = snap_rx.clone();
    let first = control.snapshot();
    let controls_ctl = controls.clone();
    let rt_sched = opts.realtime_scheduling;
    let dt = control.dt();
    let source = prepared.source.clone();
    std::thread::scope(|scope| {
        let ctl = std::thread::Builder::new()
            .name("thera-control".into())
            .spawn_scoped(scope, move || {
                let rt = if rt_sched {
                    Some(crate::clock::setup_realtime_thread())
                } else {
                    None
                };
                let mut clock = RealtimeClock::new(Duration::from_secs_f64(dt));
                let mut script_gone = false;
                let mut n: u64 = 0;
                loop {
                    if !script_gone && !control.apply_pending(&cmd_rx) {
                        script_gone = true;
                        control.latch_all(StopCause::ScriptLost);
                    }
                    // Operator requests (the monitor); a closed channel is fine.
                    control.apply_pending(&controls_ctl.operator_rx);
                    if controls_ctl.stop.load(Ordering::SeqCst) && control.stop_cause().is_none() {
                        control.latch_all(controls_ctl.stop_cause());
                    }
                    control.tick();
                    n += 1;
                    if n % ticks_per_script == 0 {
                        let s = control.snapshot();
                        publish(&snap_tx, &snap_rx_ctl, s);
                        if let Some(o) = &observer {
                            publish(&o.snapshots.0, &o.snapshots.1, s);
                        }
                    }
                    // Once the script is gone: until every device is measured
                    // at rest, or the longest a stop is recorded has passed.
                    if script_gone && control.stop_over(settle_s) {
                        break;
                    }
                    clock.wait_next();
                }
                let mut out = control_output(&control);
                out.overruns = clock.overruns();
                out.worst_lateness_s = clock.worst_lateness_s();
                out.realtime = rt;
                out
            })
            .map_err(|source| SessionError::Io {
                what: "cannot start the control thread".into(),
                source,
            })?;
        let stop_flag = controls.external_stop();
        let script = std::thread::Builder::new()
            .name("thera-script".into())
            .stack_size(script::SCRIPT_STACK_BYTES)
            .spawn_scoped(scope, move || {
                let backend = Box::new(RealtimeBackend {
                    tx: cmd_tx,
                    snaps: snap_rx,
                    latest: first,
                });
                let host = Rc::new(RefCell::new(Host::new(
                    backend, devices, period, stop_flag, overrides, limits,
                )));
                run_script(compile_protocol(&source, limits), host, kinds, settle_s)
                // Dropping the host closes the command channel: the control
                // thread then finishes once every device is safe.
            })
            .map_err(|source| SessionError::Io {
                what: "cannot start the script thread".into(),
                source,
            })?;
        let script_out = script.join().unwrap_or(ScriptOutput {
            end: ScriptEnd::Halted(Halt::ControlLost("the script thread panicked".into())),
            params: Vec::new(),
        });
        let control_out = ctl
            .join()
            .map_err(|_| SessionError::Setup("the control thread panicked".into()))?;
        Ok((script_out, control_out))
    })
}

fn host_name() -> String {
    std::fs::read_to_string("/etc/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}
