//! The real-time backend: the control loop on its own thread, paced by the
//! wall clock, and the script on another, the two joined by channels — the
//! script's commands one way, the newest snapshot the other (a latest-value
//! hand-off: the control loop never waits for a reader).

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use crossbeam::channel::{bounded, Receiver, Sender};

use super::script_run::{compile_protocol, run_script, ScriptOutput};
use super::{control_output, ControlOutput, Observer, SessionControls};
use crate::clock::{setup_realtime_thread, RealtimeClock};
use crate::control::{Command, ControlLoop, Snapshot};
use crate::device::DeviceKind;
use crate::error::SessionError;
use crate::prepare::{Prepared, SessionOptions};
use crate::script::{self, Backend, ControlLost, Host, ScriptLimits};
use crate::supervisor::StopCause;

/// The script's side of the channels to the control thread.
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
}

/// A panic's message, as `panic!` gave it.
fn panic_text(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "(no message)".into())
}

/// Publish `s` on a latest-value channel: replace what the reader has not taken.
fn publish(tx: &Sender<Snapshot>, rx: &Receiver<Snapshot>, s: Snapshot) {
    if tx.try_send(s).is_err() {
        let _ = rx.try_recv();
        let _ = tx.try_send(s);
    }
}

/// What the real-time script thread needs besides the session itself.
pub(super) struct RealtimeScript {
    /// The session's devices, by name, in slot order.
    pub devices: Vec<(String, &'static dyn DeviceKind)>,
    /// Script period, s of session time.
    pub period: f64,
    /// `--set` values, by parameter name.
    pub overrides: BTreeMap<String, f64>,
    /// The sandbox's limits.
    pub limits: ScriptLimits,
    /// Time allowed after the script for every device to reach its safe state.
    pub settle_s: f64,
    /// Control ticks per script period (a snapshot is published every so many).
    pub ticks_per_script: u64,
}

/// Run the session on the wall clock: the control thread ticks until the
/// script is gone and every device is measured at rest (or the longest a
/// stop is recorded has passed); a script that vanishes stops every device.
pub(super) fn run_realtime(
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
                    Some(setup_realtime_thread())
                } else {
                    None
                };
                let mut clock = RealtimeClock::new(Duration::from_secs_f64(dt));
                // A stop request wakes this thread: the stop is latched at
                // the tick that follows at once, not at the next deadline.
                controls_ctl.wake_on_stop(std::thread::current());
                let mut script_gone = false;
                let mut n: u64 = 0;
                // A panic on this thread (a bug in a controller, a plant or
                // the loop) is caught at its tick: the thread lives on and
                // runs every device's protective stop; if the stop panics
                // too, the plants are left to their own reaction to a lost
                // master (a drive's 0x6007) and the outcome says so.
                let mut failure: Option<String> = None;
                let mut stop_failed = false;
                loop {
                    let ticked = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        if !script_gone && !control.apply_pending(&cmd_rx) {
                            script_gone = true;
                            control.latch_all(StopCause::ScriptLost);
                        }
                        // Operator requests (the monitor); a closed channel is fine.
                        control.apply_pending(&controls_ctl.operator_rx);
                        if controls_ctl.stop.load(Ordering::SeqCst)
                            && control.stop_cause().is_none()
                        {
                            control.latch_all(controls_ctl.stop_cause());
                        }
                        control.tick();
                        n += 1;
                        if n % ticks_per_script == 0 {
                            let mut s = control.snapshot();
                            s.lateness = Some(clock.lateness().live(clock.overruns()));
                            publish(&snap_tx, &snap_rx_ctl, s);
                            if let Some(o) = &observer {
                                publish(&o.snapshots.0, &o.snapshots.1, s);
                            }
                        }
                        // Once the script is gone: until every device is measured
                        // at rest, or the longest a stop is recorded has passed.
                        script_gone && control.stop_over(settle_s)
                    }));
                    match ticked {
                        Ok(true) => break,
                        Ok(false) => {}
                        Err(panic) => {
                            let what = panic_text(panic.as_ref());
                            if let Some(first) = failure.take() {
                                failure = Some(format!(
                                    "{first}; the protective stop failed too ({what}): the plants were left to their own reaction to the master's loss"
                                ));
                                stop_failed = true;
                                break;
                            }
                            failure = Some(format!("the control thread panicked: {what}"));
                            // Every device's stop (one latched before goes
                            // on: the first cause wins); the outcome is the
                            // lost thread's all the same.
                            control.latch_all(StopCause::ControlLost);
                        }
                    }
                    clock.wait_next_or(&controls_ctl.stop);
                    control.note_wake_lateness(clock.last_lateness_ns());
                }
                // The plants' end (a drive's orderly shut-down) only after a
                // stop that ran: after a second panic it could panic again.
                if !stop_failed
                    && std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        control.finish_plants()
                    }))
                    .is_err()
                {
                    failure = Some(format!(
                        "{}the plants' end panicked",
                        failure.map_or(String::new(), |f| format!("{f}; "))
                    ));
                }
                let mut out = control_output(&control);
                out.failure = failure;
                out.overruns = clock.overruns();
                out.worst_lateness_s = clock.worst_lateness_s();
                out.lateness = Some(clock.lateness().summary(clock.overruns()));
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
                let backend = RealtimeBackend {
                    tx: cmd_tx,
                    snaps: snap_rx,
                    latest: first,
                };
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
        let script_out = script.join().unwrap_or_else(|_| ScriptOutput::panicked());
        let control_out = ctl
            .join()
            .map_err(|_| SessionError::Setup("the control thread panicked".into()))?;
        Ok((script_out, control_out))
    })
}
