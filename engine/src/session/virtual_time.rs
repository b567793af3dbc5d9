//! The virtual-time backend: the script thread steps the control loop
//! itself, one script period at a time, as fast as it can compute (a
//! dry-run). It honours the external stop (Ctrl-C, a signal) at every step.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;

use crossbeam::channel::{bounded, Sender};

use super::script_run::{compile_protocol, run_script, ScriptOutput};
use super::SessionControls;
use crate::control::{Command, ControlLoop, Snapshot};
use crate::device::DeviceKind;
use crate::script::{self, Backend, ControlLost, Host, ScriptLimits};
use crate::supervisor::StopCause;

/// The control loop, stepped by the script thread in virtual time.
pub(super) struct VirtualBackend {
    /// The loop; given back at the end for the session's account.
    pub control: ControlLoop,
    controls: SessionControls,
}

impl VirtualBackend {
    /// Latch the external stop on every device once it is requested.
    fn check(&mut self) {
        if self.controls.stop.load(Ordering::SeqCst) && self.control.stop_cause().is_none() {
            let c = self.controls.stop_cause();
            self.control.latch_all(c);
        }
    }
}

impl Backend for VirtualBackend {
    fn send(&mut self, seq: u64, cmd: Command) {
        self.control.apply(seq, cmd);
    }
    fn step(&mut self, period: f64, out: &mut Snapshot) -> Result<(), ControlLost> {
        self.check();
        let t = self.control.t() + period;
        self.control.run_until(t);
        self.control.snapshot_into(out);
        Ok(())
    }
    fn refresh(&mut self) -> Snapshot {
        self.check();
        self.control.snapshot()
    }
}

/// What the virtual-time script thread receives once the session is set up.
pub(super) struct VirtualStart {
    /// The control loop, its devices and recording in place.
    pub control: ControlLoop,
    /// The session's external controls.
    pub controls: SessionControls,
    /// The session's devices, by name, in slot order.
    pub devices: Vec<(String, &'static dyn DeviceKind)>,
    /// Script period, s of session time.
    pub period: f64,
    /// The stop request as the script host reads it.
    pub stop_flag: script::ExternalStop,
    /// `--set` values, by parameter name.
    pub overrides: BTreeMap<String, f64>,
    /// Time allowed after the script for every device to reach its safe state.
    pub settle_s: f64,
}

/// The virtual-time script thread's result: the script's end, the loop it
/// stepped, and why that loop failed if it did (its protective stop
/// panicked: the plants were left as they were); or why there is no
/// session to account for.
pub(super) type VirtualEnd = Result<(ScriptOutput, ControlLoop, Option<String>), String>;

/// Start the script thread of a virtual-time session: it compiles the
/// protocol, waits for the [`VirtualStart`] (none comes if the set-up
/// fails: it then ends), runs the script stepping the loop itself, and
/// completes the protective stop.
pub(super) fn spawn_virtual_script(
    source: &str,
    kinds: &[&'static dyn DeviceKind],
    limits: ScriptLimits,
) -> std::io::Result<(Sender<VirtualStart>, JoinHandle<VirtualEnd>)> {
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
            let backend = VirtualBackend {
                control: start.control,
                controls: start.controls,
            };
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
            let mut control = host.into_inner().into_backend().control;
            let out = match out {
                Ok(out) => out,
                Err(_) => {
                    let c = &mut control;
                    let settled = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        c.latch_all(StopCause::ScriptLost);
                        while !c.stop_over(settle_s) {
                            c.tick();
                        }
                    }));
                    if settled.is_err() {
                        // The recording says so: the plants were left as
                        // they were (in virtual time nothing moves on).
                        let why = "the script thread panicked, and the protective stop panicked too: the plants were left as they were".to_string();
                        control.flush_rows();
                        return Ok((ScriptOutput::panicked(), control, Some(why)));
                    }
                    ScriptOutput::panicked()
                }
            };
            // The last rows go to the recorder now, to be written while this
            // thread ends and the session is wound up.
            control.flush_rows();
            Ok((out, control, None))
        })?;
    Ok((start_tx, thread))
}
