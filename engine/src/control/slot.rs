//! One device in the loop: its controller, plant and supervisor, and the
//! fixed-size arrays a tick reads and writes (sensors, telemetry with the
//! commands in their columns, parameters, notices, clamps).

use super::DeviceEnd;
use crate::capacity::{MAX_ACTUATORS, MAX_CHANNELS, MAX_PARAMS, MAX_SENSORS};
use crate::device::{Controller, DeviceKind, Notices, Plant, TickIo};
use crate::envelope::Envelope;
use crate::spec::DeviceSpec;
use crate::supervisor::{ClampEvent, Supervisor};

/// One device in the loop.
pub struct Slot {
    /// Session name of the device.
    pub name: String,
    /// Script-side checks.
    pub kind: &'static dyn DeviceKind,
    pub(super) spec: &'static DeviceSpec,
    pub(super) ctl: Box<dyn Controller>,
    pub(super) plant: Box<dyn Plant>,
    pub(super) sup: Supervisor,
    pub(super) sensors: [f64; MAX_SENSORS],
    pub(super) n_sensors: usize,
    /// Controller channels, actuators and parameters of `spec` (read every tick).
    pub(super) nc: usize,
    pub(super) na: usize,
    pub(super) np: usize,
    pub(super) tel: [f64; MAX_CHANNELS],
    pub(super) params: [f64; MAX_PARAMS],
    pub(super) mode: usize,
    pub(super) notices: Notices,
    pub(super) clamps: [Option<ClampEvent>; MAX_ACTUATORS],
    /// How the plant left its actuators at the end (a plant that has an
    /// end state of its own), once it did.
    pub(super) plant_end: Option<crate::device::PlantEnd>,
    /// Its park: the lowering to its rest before the plant lets it go.
    pub(super) park: super::park::Park,
}

impl Slot {
    /// A slot for a device with the given envelope in force.
    pub fn new(
        name: String,
        kind: &'static dyn DeviceKind,
        ctl: Box<dyn Controller>,
        plant: Box<dyn Plant>,
        envelope: Envelope,
    ) -> Slot {
        let spec = kind.spec();
        assert!(
            spec.telemetry_len() <= MAX_CHANNELS
                && spec.params.len() <= MAX_PARAMS
                && spec.actuators.len() <= MAX_ACTUATORS,
            "device kind `{}` declares more channels, parameters or actuators than the engine holds",
            spec.kind
        );
        let mut params = [0.0; MAX_PARAMS];
        for (i, p) in spec.params.iter().enumerate() {
            params[i] = p.default;
        }
        let n_sensors = plant.sensor_names().len().min(MAX_SENSORS);
        Slot {
            name,
            kind,
            spec,
            ctl,
            plant,
            sup: Supervisor::new(spec, envelope),
            sensors: [0.0; MAX_SENSORS],
            n_sensors,
            nc: spec.channels.len(),
            na: spec.actuators.len(),
            np: spec.params.len(),
            tel: [0.0; MAX_CHANNELS],
            params,
            mode: 0,
            notices: Notices::default(),
            clamps: [None; MAX_ACTUATORS],
            plant_end: None,
            park: super::park::Park::new(spec),
        }
    }

    /// Set a parameter before the session starts (a patient's value); returns the old one.
    pub fn set_param(&mut self, param: usize, value: f64) -> f64 {
        std::mem::replace(&mut self.params[param], value)
    }

    /// The controller, for the report.
    pub fn controller(&self) -> &dyn Controller {
        self.ctl.as_ref()
    }

    /// The plant is simulated.
    pub fn simulated(&self) -> bool {
        self.plant.is_simulated()
    }

    /// What the report is told of this device at the end of the session.
    pub fn end(&self) -> DeviceEnd {
        DeviceEnd {
            name: self.name.clone(),
            spec: self.spec,
            summary: self.ctl.summary(),
            metrics: self.ctl.metrics(),
            simulated: self.plant.is_simulated(),
            approaches: self.sup.approaches(),
            stop: self.sup.stop_state().copied(),
            telemetry: self.tel[..self.nc + self.na].to_vec(),
            plant_end: self.plant_end.clone(),
            park: self.park.state,
        }
    }

    /// The controller, and what it reads and writes this tick. The commands
    /// are written straight into their telemetry columns.
    #[inline]
    pub(super) fn tick_io(&mut self, t: f64, dt: f64) -> (&mut dyn Controller, TickIo<'_>) {
        let (telemetry, command) = self.tel.split_at_mut(self.nc);
        let io = TickIo {
            t,
            dt,
            sensors: &self.sensors[..self.n_sensors],
            params: &self.params[..self.np],
            mode: self.mode,
            envelope: &self.sup.envelope,
            telemetry,
            command: &mut command[..self.na],
            notices: &mut self.notices,
        };
        (self.ctl.as_mut(), io)
    }
}
