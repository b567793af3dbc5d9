//! The device contract (contract 1): a controller (the paper's control law,
//! written once) plus a plant (a simulated body or a hardware driver). The
//! engine steps both every control tick, with the safety supervisor between
//! them, and never lets a script run inside a tick.

use crate::capacity::MAX_NOTICES;
use crate::envelope::Envelope;
use crate::spec::DeviceSpec;

/// What the simulated patient is doing, set by `activity()` in a protocol.
/// Hardware plants record it and otherwise ignore it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activity {
    /// Seated, limb relaxed (the default).
    Seated,
    /// Standing still.
    Standing,
    /// Walking on level ground (gait-like voluntary effort).
    Walking,
    /// Walking up a flight of stairs.
    StairsUp,
    /// Walking down a flight of stairs.
    StairsDown,
    /// Walking up a slope.
    SlopeUp,
    /// Walking down a slope.
    SlopeDown,
}

impl Activity {
    /// Every activity with its script name.
    pub const ALL: [(Activity, &'static str); 7] = [
        (Activity::Seated, "seated"),
        (Activity::Standing, "standing"),
        (Activity::Walking, "walking"),
        (Activity::StairsUp, "stairs_up"),
        (Activity::StairsDown, "stairs_down"),
        (Activity::SlopeUp, "slope_up"),
        (Activity::SlopeDown, "slope_down"),
    ];
    /// Any kind of walking (level or stairs).
    pub fn is_walking(self) -> bool {
        matches!(
            self,
            Activity::Walking
                | Activity::StairsUp
                | Activity::StairsDown
                | Activity::SlopeUp
                | Activity::SlopeDown
        )
    }
    /// Script name.
    pub fn name(self) -> &'static str {
        Self::ALL
            .iter()
            .find(|(a, _)| *a == self)
            .map(|(_, n)| *n)
            .unwrap_or("seated")
    }
    /// Parse a script name.
    pub fn parse(name: &str) -> Option<Activity> {
        Self::ALL.iter().find(|(_, n)| *n == name).map(|(a, _)| *a)
    }
}

/// A fault reported by the plant itself (driver error, lost encoder, ...).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlantFault {
    /// Machine-matchable code, unique within the device kind.
    pub code: u16,
    /// Human-readable description.
    pub what: &'static str,
}

/// Result of one sensor read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SenseStatus {
    /// Sequence number of the newest sample; it must change every tick on a
    /// healthy sensor. The supervisor counts ticks without change (stale sensor).
    pub sample_seq: u64,
    /// A fault the plant detected itself.
    pub fault: Option<PlantFault>,
}

/// The plant: what a hardware backend replaces (contract 1).
pub trait Plant: Send {
    /// Names of the raw sensor values, in the order `sense` writes them.
    fn sensor_names(&self) -> &'static [&'static str];
    /// Read the sensors at the current instant into `out` (`sensor_names().len()` values).
    fn sense(&mut self, out: &mut [f64]) -> SenseStatus;
    /// Apply the (already supervised) actuator command for the next `dt` seconds.
    fn actuate(&mut self, command: &[f64], dt: f64);
    /// What the patient is doing (simulation only; hardware ignores it).
    fn set_activity(&mut self, activity: Activity);
    /// True for simulated bodies.
    fn is_simulated(&self) -> bool;
    /// Start the plant's log of its bus traffic at `path` (a CANopen
    /// plant's candump frame log, beside the telemetry), the frames of its
    /// bring-up first. It writes on a thread of its own: the control thread
    /// only hands it each frame, and `wait` (virtual time) makes it wait
    /// for the writer rather than lose a line. A plant without a bus logs
    /// nothing.
    fn start_frame_log(&mut self, path: &std::path::Path, wait: bool) -> std::io::Result<()> {
        let _ = (path, wait);
        Ok(())
    }
    /// Before its end, must the device be lowered to its rest (the park,
    /// [`crate::spec::ParkSpec`])? Some — with what gravity does to its
    /// load — for a plant that will let the device go with nothing holding
    /// it (a gravity-loaded joint on drives whose declared hold does not
    /// keep it); none for one that holds it, or has nothing to let go (a
    /// simulated body).
    fn park_before_end(&self) -> Option<&'static str> {
        None
    }
    /// At the session's end, once every device is at rest: leave the
    /// actuators in their end state (on hardware, the drives' safe state in
    /// drive terms) and say, from what the plant measured, whether they
    /// reached it. A simulated body has nothing to leave (`None`).
    fn finish(&mut self) -> Option<PlantEnd> {
        None
    }
}

/// The simulated body standing in for a device on a real bus in a dry-run
/// (whose bus is checked, not opened): the body's plant, asking for the
/// park the bus's plant would ask for, so that a dry-run of a protocol on a
/// rig whose hold cannot keep a load lowers it at the end as the session
/// on hardware will (and says so when it cannot).
pub struct StandIn {
    /// The simulated body.
    pub plant: Box<dyn Plant>,
    /// What the bus's plant's [`Plant::park_before_end`] says.
    pub park: Option<&'static str>,
}

impl Plant for StandIn {
    fn sensor_names(&self) -> &'static [&'static str] {
        self.plant.sensor_names()
    }
    fn sense(&mut self, out: &mut [f64]) -> SenseStatus {
        self.plant.sense(out)
    }
    fn actuate(&mut self, command: &[f64], dt: f64) {
        self.plant.actuate(command, dt)
    }
    fn set_activity(&mut self, activity: Activity) {
        self.plant.set_activity(activity)
    }
    fn is_simulated(&self) -> bool {
        self.plant.is_simulated()
    }
    fn start_frame_log(&mut self, path: &std::path::Path, wait: bool) -> std::io::Result<()> {
        self.plant.start_frame_log(path, wait)
    }
    fn park_before_end(&self) -> Option<&'static str> {
        self.park
    }
    fn finish(&mut self) -> Option<PlantEnd> {
        self.plant.finish()
    }
}

/// How a plant's actuators were left at the session's end.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlantEnd {
    /// The end state was reached, as measured.
    pub reached: bool,
    /// What was asked and what was measured, node by node.
    pub what: String,
}

/// A notice a controller raises from inside a tick (e.g. near a singularity).
/// Static text only: nothing is allocated on the control path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Notice {
    /// Machine-matchable code.
    pub code: &'static str,
    /// Human-readable text.
    pub what: &'static str,
    /// The value that raised it.
    pub value: f64,
}

/// Fixed-capacity list of notices raised in one tick.
#[derive(Debug, Default)]
pub struct Notices {
    items: [Option<Notice>; MAX_NOTICES],
}

impl Notices {
    /// Raise a notice; silently dropped past capacity.
    pub fn push(&mut self, n: Notice) {
        if let Some(slot) = self.items.iter_mut().find(|s| s.is_none()) {
            *slot = Some(n);
        }
    }
    /// No notice is pending (notices fill from the front).
    pub fn is_empty(&self) -> bool {
        self.items[0].is_none()
    }
    /// Take every notice, leaving the list empty.
    pub fn drain(&mut self) -> impl Iterator<Item = Notice> + '_ {
        self.items.iter_mut().filter_map(|s| s.take())
    }
}

/// What a controller sees and writes in one control tick.
pub struct TickIo<'a> {
    /// Session time at the start of the tick, s.
    pub t: f64,
    /// Control period, s.
    pub dt: f64,
    /// Raw sensor values from the plant.
    pub sensors: &'a [f64],
    /// Parameter values (validated against their ranges).
    pub params: &'a [f64],
    /// Current mode index.
    pub mode: usize,
    /// The envelope in force (hardware ∩ patient ∩ protocol).
    pub envelope: &'a Envelope,
    /// Controller telemetry channels to fill (`spec.channels.len()` values).
    pub telemetry: &'a mut [f64],
    /// Actuator commands to fill (`spec.actuators.len()` values).
    pub command: &'a mut [f64],
    /// Notices raised this tick.
    pub notices: &'a mut Notices,
}

/// A summary line for the dry-run report.
#[derive(Debug, Clone, PartialEq)]
pub struct SummaryItem {
    /// What is summarised (e.g. "ROM reached").
    pub label: String,
    /// The value, already formatted with its unit.
    pub value: String,
}

/// One number of a device's end-of-session summary (what a trial gives as
/// a distribution over its patients): a name in snake case with its unit.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Metric {
    /// Name, snake case (a CSV column: `knee.rom_deg`).
    pub name: &'static str,
    /// Unit (`1` for a count or a ratio).
    pub unit: &'static str,
    /// Value (NaN when the session never measured it: no ROM before a stop
    /// at the first tick).
    pub value: f64,
}

impl Metric {
    /// A metric.
    pub const fn new(name: &'static str, unit: &'static str, value: f64) -> Metric {
        Metric { name, unit, value }
    }
}

/// The controller: the paper's control law (contract 1). Runs on the control
/// path: implementations must not allocate, lock or do I/O in `update` and
/// `protective_stop`.
pub trait Controller: Send {
    /// Switch mode (the engine has validated the index and `check_mode`).
    fn set_mode(&mut self, mode: usize, io_telemetry: &[f64]);
    /// Start a motion primitive with arguments already validated and clamped
    /// by `DeviceKind::plan_primitive`.
    fn start_primitive(&mut self, primitive: usize, args: &[f64], telemetry: &[f64]);
    /// True while a primitive started by `start_primitive` is still running.
    fn busy(&self) -> bool;
    /// The operator paused (true) or resumed (false) the session: go to the
    /// device's hold state — motion primitives freeze where they are, nothing
    /// new is triggered — until resumed. Document the hold state per device.
    fn set_paused(&mut self, _paused: bool) {}
    /// One control tick in normal operation.
    fn update(&mut self, io: &mut TickIo<'_>);
    /// One control tick of the protective stop, `since` seconds after it
    /// began: drive the device towards its documented safe state. Whether
    /// the safe state is reached is not the controller's to say: the
    /// supervisor decides it from the measured state (SAFE-010).
    fn protective_stop(&mut self, io: &mut TickIo<'_>, since: f64);
    /// One control tick of the park, `since` seconds after it began: once
    /// the stop has reached its safe state, and only where the plant asks
    /// for it, lower the device to its rest as its
    /// [`crate::spec::ParkSpec`] documents. As for the stop, whether it is
    /// at rest is the supervisor's to decide from the measured state. A
    /// kind without a park holds its stop (the default).
    fn park(&mut self, io: &mut TickIo<'_>, since: f64) {
        self.protective_stop(io, since);
    }
    /// Summary of the session for the report (called once, off the control path).
    fn summary(&self) -> Vec<SummaryItem>;
    /// The summary's numbers, always the same names in the same order for
    /// a kind (called once, off the control path).
    fn metrics(&self) -> Vec<Metric>;
}

/// A clamp applied while planning a primitive, reported to the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanNote {
    /// What was changed and why.
    pub what: String,
}

/// The script-side half of a device kind: pure checks run before a request is
/// sent to the control loop, so that refusals reach the script with a position.
pub trait DeviceKind: Send + Sync {
    /// The static description.
    fn spec(&self) -> &'static DeviceSpec;
    /// The sections of a patient profile's `[KIND]` table this kind reads
    /// besides `limits` and `params` (which the engine reads).
    fn profile_sections(&self) -> &'static [&'static str] {
        &["body"]
    }
    /// Refuse a mode change the device cannot make now (e.g. uncalibrated).
    fn check_mode(&self, _mode: usize, _telemetry: &[f64]) -> Result<(), DeviceError> {
        Ok(())
    }
    /// Validate a primitive call and clamp its arguments into the envelope.
    /// `args` are finite (checked by the engine) and may be changed in place.
    fn plan_primitive(
        &self,
        primitive: usize,
        args: &mut [f64],
        params: &[f64],
        telemetry: &[f64],
        envelope: &Envelope,
    ) -> Result<Vec<PlanNote>, DeviceError>;
    /// How long the primitive is expected to take, s (for the script-side timeout).
    fn primitive_duration(&self, primitive: usize, args: &[f64]) -> f64;
}

/// Why a device kind refused a request, or could not be built. Crosses the
/// device contract typed: the engine says where (the script position, the
/// device's name) and the kind says what.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DeviceError {
    /// A mode or motion the device will not take now, or arguments it
    /// cannot use: why, and what it accepts.
    #[error("{0}")]
    Refused(String),
    /// The patient profile gives this device no body it can simulate.
    #[error(transparent)]
    Patient(#[from] crate::patient::PatientError),
    /// No device of this kind is registered.
    #[error("no device kind `{kind}`; kinds: {known}")]
    UnknownKind {
        /// The kind asked for.
        kind: String,
        /// The kinds there are, comma-separated.
        known: String,
    },
}

/// A device ready to run: its kind, controller and plant.
pub struct DeviceParts {
    /// Script-side checks.
    pub kind: &'static dyn DeviceKind,
    /// Control law.
    pub controller: Box<dyn Controller>,
    /// Simulated body or hardware driver.
    pub plant: Box<dyn Plant>,
}

/// The catalogue of device kinds, implemented by the devices crate.
pub trait Registry: Sync {
    /// Every device kind.
    fn kinds(&self) -> Vec<&'static dyn DeviceKind>;
    /// Build a simulated device of `kind` for `patient`, seeded with `seed`.
    fn build_simulated(
        &self,
        kind: &str,
        patient: &crate::patient::PatientProfile,
        seed: u64,
    ) -> Result<DeviceParts, DeviceError>;
    /// Build a device of `kind` whose plant is CiA 402 drives on a CAN bus,
    /// as the rig describes it, running at `control_rate_hz` (one SYNC per
    /// control tick); on the loopback bus its drives are simulated nodes
    /// with the simulated body of `patient` (seeded with `seed`) behind
    /// them. A kind without a CANopen map refuses.
    fn build_canopen(
        &self,
        kind: &str,
        device: &crate::rig::CanopenDevice,
        patient: &crate::patient::PatientProfile,
        seed: u64,
        control_rate_hz: f64,
    ) -> Result<DeviceParts, DeviceError> {
        let _ = (device, patient, seed, control_rate_hz);
        Err(DeviceError::Refused(format!(
            "the {kind} has no CANopen backend: run it simulated"
        )))
    }
    /// Check a rig's CANopen description of a `kind` without opening its
    /// bus: every drive and input the kind's map needs, their scaling and
    /// their PDOs and the bus load they make at `control_rate_hz` (what a
    /// dry-run does for a device on a real bus, which it then runs
    /// simulated). Returns what its plant's
    /// [`Plant::park_before_end`] would say on that bus, so that the
    /// simulated stand-in parks as the real plant would ([`StandIn`]).
    fn check_canopen(
        &self,
        kind: &str,
        device: &crate::rig::CanopenDevice,
        control_rate_hz: f64,
    ) -> Result<Option<&'static str>, DeviceError> {
        let _ = (device, control_rate_hz);
        Err(DeviceError::Refused(format!(
            "the {kind} has no CANopen backend: run it simulated"
        )))
    }
    /// Look a kind up by name.
    fn kind(&self, name: &str) -> Option<&'static dyn DeviceKind> {
        self.kinds().into_iter().find(|k| k.spec().kind == name)
    }
}
