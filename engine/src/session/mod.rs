//! A session from start to end: validate the protocol before any motion,
//! build the devices, open the recording, run the script against the control
//! loop on the chosen clock, and end — whatever the way out — in a recorded
//! protective stop (SAFE-012) with an outcome.
//!
//! | part | what it holds |
//! |------|---------------|
//! | this module | [`run_session`]: the session put together, from the prepared protocol to its outcome |
//! | `manifest` | `manifest.json`, as one typed description |
//! | `recording` | the session directory, the recorder thread, and the close |
//! | `script_run` | the script side, the same on either clock |
//! | `virtual_time` | the virtual-time backend: the script steps the loop itself |
//! | `realtime` | the real-time backend: a paced control thread and a script thread |

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::Thread;

use crossbeam::channel::{bounded, Receiver, Sender};

use crate::clock::{ClockKind, RealtimeReport};
use crate::control::{Command, ControlLoop, DeviceEnd, Slot, Snapshot};
use crate::device::{DeviceKind, DeviceParts, Registry};
use crate::envelope::Envelope;
use crate::error::SessionError;
use crate::event::{Event, EventKind, LimitRequest, Origin, ParamChange};
use crate::prepare::{
    patient_envelope, patient_params, prepare_source, read_protocol, PatientNarrowing,
    SessionOptions,
};
use crate::report::{Report, ReportInput};
use crate::rig::{Backend, Transport};
use crate::script;
use crate::supervisor::StopCause;

mod manifest;
mod realtime;
mod recording;
mod script_run;
mod virtual_time;

use manifest::{DeviceEntry, Manifest};
use realtime::{run_realtime, RealtimeScript};
use recording::Recording;
use virtual_time::{spawn_virtual_script, VirtualStart};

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
    /// The thread a stop request wakes: the real-time control thread,
    /// whose wait for its next deadline the request cuts short.
    sleeper: Arc<Mutex<Option<Thread>>>,
    operator_tx: Sender<(u64, Command)>,
    operator_rx: Receiver<(u64, Command)>,
}

impl Default for SessionControls {
    fn default() -> Self {
        let (operator_tx, operator_rx) = bounded(256);
        SessionControls {
            stop: Arc::default(),
            cause: Arc::default(),
            sleeper: Arc::default(),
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
    /// reads the cause that raised it; then the thread given to
    /// [`wake_on_stop`](Self::wake_on_stop) is woken, so that a real-time
    /// control loop latches the stop now instead of at its next deadline.
    pub fn request_stop(&self, cause: i32) {
        let _ = self
            .cause
            .compare_exchange(NO_CAUSE, cause, Ordering::SeqCst, Ordering::SeqCst);
        self.stop.store(true, Ordering::SeqCst);
        // A poisoned lock still holds the handle: wake it all the same.
        let sleeper = self.sleeper.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(t) = sleeper.as_ref() {
            t.unpark();
        }
    }

    /// Wake `thread` on every stop request from now on (the real-time
    /// control thread, which waits with
    /// [`RealtimeClock::wait_next_or`](crate::clock::RealtimeClock::wait_next_or)
    /// on [`stop`](Self::stop)).
    pub fn wake_on_stop(&self, thread: Thread) {
        *self.sleeper.lock().unwrap_or_else(|p| p.into_inner()) = Some(thread);
    }

    pub(crate) fn stop_cause(&self) -> StopCause {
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
    /// What could not be written after the session ended (its
    /// `report.json`), for the command line to say: the session and its
    /// recording are complete without it.
    pub warnings: Vec<String>,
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
    /// The control loop's wake-up lateness (real time).
    lateness: Option<crate::latency::Summary>,
    realtime: Option<RealtimeReport>,
    /// Why the control thread failed (a panic caught on it), if it did:
    /// the session is then a lost thread whatever stop was latched.
    failure: Option<String>,
}

/// The control side's account of a loop that has ended (the real-time
/// figures are added by the real-time backend).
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
        lateness: None,
        realtime: None,
        failure: None,
    }
}

/// The rate the session's control loop ticks at, Hz: contract 2 runs every
/// device at its kind's control rate ([`DeviceSpec::control_rate_hz`]), and
/// one loop ticks for all of them, so at the fastest of their rates (a kind
/// that declares a slower one is then controlled more often than it asks,
/// with the tick's own dt). `without_devices` for a protocol that uses none.
///
/// [`DeviceSpec::control_rate_hz`]: crate::spec::DeviceSpec::control_rate_hz
pub fn session_rate(devices: &[(String, &'static dyn DeviceKind)], without_devices: f64) -> f64 {
    devices
        .iter()
        .map(|(_, k)| k.spec().control_rate_hz)
        .reduce(f64::max)
        .unwrap_or(without_devices)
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
    /// The file of its bus's frame log in the recording (a device on a
    /// bus: CANopen, the loopback bus included).
    frame_log: Option<String>,
}

/// Build every device of the session with its envelope (hardware ∩
/// patient) and the parameters the patient sets, and describe each for the
/// manifest.
fn set_up_devices(
    opts: &SessionOptions,
    registry: &dyn Registry,
    devices: &[(String, &'static dyn DeviceKind)],
) -> Result<(Vec<DeviceSetup>, Vec<DeviceEntry>), SessionError> {
    let mut setups = Vec::new();
    let mut entries = Vec::new();
    for (i, (name, kind)) in devices.iter().enumerate() {
        let (envelope, narrowed) = patient_envelope(*kind, &opts.patient)?;
        let params = patient_params(*kind, &opts.patient)?;
        let kind_name = kind.spec().kind;
        let seed = opts.seed.wrapping_add(i as u64);
        let backend = opts.rig.as_ref().and_then(|r| r.devices.get(kind_name));
        // In virtual time a device on a real bus is checked, not opened:
        // its mapping is validated and it runs simulated.
        let virtual_bus = |c: &crate::rig::CanopenDevice| {
            opts.clock == ClockKind::Virtual && c.bus.transport != Transport::Loopback
        };
        let parts = match backend {
            Some(Backend::Canopen(c)) if virtual_bus(c) => registry
                .check_canopen(kind_name, c, opts.control_rate_hz)
                .and_then(|park| {
                    let mut parts = registry.build_simulated(kind_name, &opts.patient, seed)?;
                    parts.plant = Box::new(crate::device::StandIn {
                        plant: parts.plant,
                        park,
                    });
                    Ok(parts)
                }),
            Some(Backend::Canopen(c)) => {
                registry.build_canopen(kind_name, c, &opts.patient, seed, opts.control_rate_hz)
            }
            Some(Backend::Simulated) | None => {
                registry.build_simulated(kind_name, &opts.patient, seed)
            }
        }
        .map_err(|source| SessionError::Device {
            device: name.clone(),
            source,
        })?;
        crate::capacity::check_device(kind.spec(), Some(parts.plant.sensor_names().len()))
            .map_err(SessionError::Setup)?;
        let frame_log = match backend {
            Some(Backend::Canopen(c)) if !virtual_bus(c) => Some(format!("{name}.candump.log")),
            _ => None,
        };
        entries.push(
            DeviceEntry::new(
                name,
                *kind,
                match backend {
                    Some(Backend::Canopen(c)) if virtual_bus(c) => "simulated",
                    Some(b) => b.name(),
                    None => "simulated",
                },
                parts.plant.is_simulated(),
                opts.control_rate_hz,
                &envelope,
                &params,
            )
            .with_frame_log(frame_log.clone()),
        );
        setups.push(DeviceSetup {
            name: name.clone(),
            kind: *kind,
            parts,
            envelope,
            narrowed,
            params,
            frame_log,
        });
    }
    Ok((setups, entries))
}

/// The loop's slots from the devices set up, with the events that record
/// what the patient profile narrowed and set.
fn slots_of(setups: Vec<DeviceSetup>) -> (Vec<Slot>, Vec<EventKind>) {
    let mut slots = Vec::new();
    let mut events = Vec::new();
    for (i, setup) in setups.into_iter().enumerate() {
        for n in setup.narrowed {
            events.push(EventKind::Limit {
                request: LimitRequest {
                    device: i,
                    limit: n.limit,
                    requested: n.requested,
                    by: Origin::Patient,
                },
                applied: n.applied,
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
            events.push(EventKind::Param {
                change: ParamChange {
                    device: i,
                    param,
                    value,
                    by: Origin::Patient,
                },
                old,
            });
        }
        slots.push(slot);
    }
    (slots, events)
}

/// Everything a session checks before anything moves — the protocol read
/// and checked, the patient profile against it, every device built for
/// the patient — without running it (a trial checks every patient so
/// before its first dry-run).
pub fn check_setup(opts: &SessionOptions, registry: &dyn Registry) -> Result<(), SessionError> {
    let source = read_protocol(opts)?;
    let prepared = prepare_source(opts, registry, source)?;
    set_up_devices(opts, registry, &prepared.devices).map(|_| ())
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
    let rate = session_rate(&prepared.devices, opts.control_rate_hz);
    let opts = &SessionOptions {
        control_rate_hz: rate,
        ..opts.clone()
    };
    // Time the session goes on recording after the stop, until every
    // device is measured at rest (the longest of their documented maxima).
    let settle_s = prepared
        .devices
        .iter()
        .map(|(_, k)| k.spec().stop.record_max_s())
        .fold(0.0, f64::max);
    let (setups, device_entries) = set_up_devices(opts, registry, &prepared.devices)?;

    // The recording.
    let stem = opts
        .protocol_path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "protocol".into());
    let started = crate::clock::wall_clock_utc();
    let stamp = crate::clock::dir_stamp(&started);
    let layout = prepared.layout();
    let telemetry_rate_hz = if opts.full_rate_telemetry {
        opts.control_rate_hz
    } else {
        opts.control_rate_hz.min(100.0)
    };
    let telemetry_every = if opts.record_telemetry {
        (opts.control_rate_hz / telemetry_rate_hz).round().max(1.0) as u64
    } else {
        // The first tick's row alone.
        u64::MAX
    };
    let telemetry_rate_hz = if opts.record_telemetry {
        telemetry_rate_hz
    } else {
        0.0
    };
    let manifest = Manifest::at_start(
        opts,
        &prepared,
        &stem,
        &started,
        telemetry_rate_hz,
        device_entries,
    );
    let event_tap = observer.as_ref().and_then(|o| o.events.clone());
    let (mut recording, telemetry) = Recording::open(
        opts,
        &stem,
        &stamp,
        manifest,
        &layout,
        telemetry_every,
        event_tap,
    )?;

    let realtime = opts.clock == ClockKind::Realtime;
    // Each bus's frame log beside the telemetry, its bring-up first.
    let mut setups = setups;
    for s in &mut setups {
        if let Some(file) = &s.frame_log {
            let path = recording.dir.join(file);
            s.parts
                .plant
                .start_frame_log(&path, !realtime)
                .map_err(|source| SessionError::Io {
                    what: format!("cannot write {}", path.display()),
                    source,
                })?;
        }
    }
    let (slots, initial_events) = slots_of(setups);
    let mut control = ControlLoop::new(
        slots,
        opts.control_rate_hz,
        telemetry_every,
        telemetry,
        !realtime,
        opts.max_duration_s,
    );
    for e in initial_events {
        control.emit(e);
    }
    let period = 1.0 / opts.script_rate_hz;
    let overrides = opts.sets.clone();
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
            Ok(Ok((out, mut control, failure))) => {
                // The plants' end only after a stop that ran.
                if failure.is_none() {
                    control.finish_plants();
                }
                let mut control_out = control_output(&control);
                control_out.failure = failure;
                (out, control_out)
            }
            Ok(Err(e)) => return Err(SessionError::Setup(e)),
            Err(_) => {
                return Err(SessionError::Setup(
                    "the script thread panicked; the simulated session was stopped".into(),
                ))
            }
        }
    } else {
        let ticks_per_script = (opts.control_rate_hz / opts.script_rate_hz)
            .round()
            .max(1.0) as u64;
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
                limits: opts.limits,
                settle_s,
                ticks_per_script,
            },
        )?
    };

    // Outcome. A recorder that could not write (a full disk, a file size
    // limit) has stopped the session; whatever the stop, a recording that
    // could not be completed is the outcome, with the recorder's own error.
    let (outcome, stats) =
        recording.close(&control_out, &script_out.end.detail(), &script_out.params);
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
        recording: (!recording.scratch).then(|| recording.dir.clone()),
        lateness: control_out.lateness.clone(),
    });
    let mut warnings = Vec::new();
    if let Some(dir) = &report.recording {
        if let Err(e) = crate::record::write_report(dir, &report) {
            warnings.push(format!(
                "cannot write {}/report.json ({e}): the recording is complete, but `thera report` will show no device summaries for it",
                dir.display()
            ));
        }
    }
    Ok(SessionResult {
        report,
        recording: recording.keep(),
        warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::{RealtimeClock, Stopwatch, Wake};
    use std::time::Duration;

    #[test]
    fn a_stop_request_wakes_the_control_thread_ahead_of_its_deadline() {
        let controls = SessionControls::default();
        controls.wake_on_stop(std::thread::current());
        // Only the request's wake-up can end this wait before its deadline.
        let mut clock = RealtimeClock::new(Duration::from_secs(60));
        let requester = {
            let c = controls.clone();
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(20));
                c.request_stop(EXTERNAL_OPERATOR);
            })
        };
        let watch = Stopwatch::start();
        assert_eq!(clock.wait_next_or(&controls.stop), Wake::Request);
        // Not a timing bound: without the wake-up the wait ends at its
        // deadline, a minute on; with it, some milliseconds after the request.
        assert!(
            watch.elapsed_s() < 30.0,
            "woken by the request, not the deadline"
        );
        requester.join().unwrap();
        assert_eq!(controls.stop_cause(), StopCause::Operator);
    }
}
