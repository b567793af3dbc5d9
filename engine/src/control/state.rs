//! The control loop's state as seen from outside it: the [`Snapshot`]
//! copied out for the script and the monitor, and what the report is told
//! of each device at the end ([`DeviceEnd`]).

use crate::capacity::{MAX_CHANNELS, MAX_DEVICES, MAX_PARAMS};
use crate::device::{Metric, SummaryItem};
use crate::envelope::Envelope;
use crate::spec::DeviceSpec;
use crate::supervisor::{Approach, StopCause, StopState};

/// One device's state as seen from outside the control loop.
#[derive(Debug, Clone, Copy)]
pub struct DeviceSnapshot {
    /// Telemetry (controller channels, then actuators).
    pub telemetry: [f64; MAX_CHANNELS],
    /// Parameter values.
    pub params: [f64; MAX_PARAMS],
    /// Mode index.
    pub mode: usize,
    /// A primitive is running.
    pub busy: bool,
    /// The latched stop, if any.
    pub stop: Option<StopState>,
    /// The envelope in force.
    pub envelope: Envelope,
    /// The plant is simulated (not hardware).
    pub simulated: bool,
}

/// The session's state as seen from outside the control loop.
#[derive(Debug, Clone, Copy)]
pub struct Snapshot {
    /// Session time, s.
    pub t: f64,
    /// Script time, s: session time less the time spent paused. Waits,
    /// timeouts and `now()` run on it.
    pub script_t: f64,
    /// The operator has paused the session.
    pub paused: bool,
    /// Ticks run.
    pub tick: u64,
    /// Sequence number of the last command applied.
    pub applied_seq: u64,
    /// The session's stop cause, once stopping.
    pub stop: Option<StopCause>,
    /// Every device has reached its safe state.
    pub all_safe: bool,
    /// A device is being lowered to its rest before its plant lets it go
    /// (the session's end waits for it).
    pub parking: bool,
    /// Devices (first `n`).
    pub devices: [DeviceSnapshot; MAX_DEVICES],
    /// Number of devices.
    pub n: usize,
    /// The control loop's wake-up lateness so far (a real-time session's;
    /// none in virtual time).
    pub lateness: Option<crate::latency::Live>,
    /// Whose parameters and envelopes `devices` hold: the loop's identity
    /// and the generation of its settings (see [`ControlLoop::snapshot_into`]).
    pub(super) settings_of: (u64, u64),
}

impl Snapshot {
    /// A session of no device at its start: what a script engine built only
    /// to describe the script API sees (see [`crate::script::reference`]).
    pub fn idle() -> Snapshot {
        let blank = DeviceSnapshot {
            telemetry: [0.0; MAX_CHANNELS],
            params: [0.0; MAX_PARAMS],
            mode: 0,
            busy: false,
            stop: None,
            envelope: Envelope::hardware(&crate::spec::EMPTY_SPEC),
            simulated: false,
        };
        Snapshot {
            t: 0.0,
            script_t: 0.0,
            paused: false,
            tick: 0,
            applied_seq: 0,
            stop: None,
            all_safe: false,
            parking: false,
            devices: [blank; MAX_DEVICES],
            n: 0,
            lateness: None,
            settings_of: (0, 0),
        }
    }
}

/// What the control loop hands the report about one device at the end of
/// a session: measured, not recounted.
#[derive(Debug, Clone)]
pub struct DeviceEnd {
    /// Session name.
    pub name: String,
    /// The device kind.
    pub spec: &'static DeviceSpec,
    /// The controller's summary.
    pub summary: Vec<SummaryItem>,
    /// The summary's numbers.
    pub metrics: Vec<Metric>,
    /// Simulated plant.
    pub simulated: bool,
    /// The closest approach of each limited channel while running: (limit
    /// index, approach).
    pub approaches: Vec<(usize, Approach)>,
    /// The latched stop.
    pub stop: Option<StopState>,
    /// The last telemetry row (controller channels, then actuators).
    pub telemetry: Vec<f64>,
    /// How the plant left its actuators at the end, as it measured (none
    /// for a plant without an end state of its own: the simulated body).
    pub plant_end: Option<crate::device::PlantEnd>,
    /// Its park (the lowering to its rest before its plant let it go).
    pub park: super::park::ParkState,
}
