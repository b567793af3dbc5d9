//! Static descriptions of a device kind: its modes, parameters, telemetry
//! channels, envelope limits, actuators, motion primitives and protective stop
//! (contract 1). The engine validates every script request against these
//! before anything reaches a control loop.

/// One telemetry channel a device publishes every control tick.
#[derive(Debug, Clone, Copy)]
pub struct ChannelSpec {
    /// Name as seen by scripts (`knee.angle`) and in `telemetry.csv`.
    pub name: &'static str,
    /// Unit, e.g. `deg`, `Nm`, `deg/s`, `1` for dimensionless.
    pub unit: &'static str,
    /// Number of decimals written to `telemetry.csv`.
    pub decimals: u8,
    /// What the channel is, including its sign convention.
    pub doc: &'static str,
}

/// One parameter a script (and, when `live`, the monitor) may set.
#[derive(Debug, Clone, Copy)]
pub struct ParamSpec {
    /// Name as seen by scripts (`knee.stiffness = 0.5`).
    pub name: &'static str,
    /// Unit of the value.
    pub unit: &'static str,
    /// Smallest accepted value.
    pub min: f64,
    /// Largest accepted value.
    pub max: f64,
    /// Value at session start.
    pub default: f64,
    /// Whether the monitor may change it while a session runs.
    pub live: bool,
    /// What the parameter does, with the typical value and its source.
    pub doc: &'static str,
}

/// A control mode of the device.
#[derive(Debug, Clone, Copy)]
pub struct ModeSpec {
    /// Name as seen by scripts (`knee.mode = "position"`).
    pub name: &'static str,
    /// What the mode does.
    pub doc: &'static str,
}

/// What the supervisor does when a limited channel leaves its envelope.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitKind {
    /// A position (range of motion) limit: leaving it is a breach.
    Position,
    /// A speed limit: leaving it is a breach.
    Speed,
    /// A force or torque limit on a measured channel: leaving it is a breach.
    Load,
}

/// A limit on a telemetry channel, checked by the supervisor every tick.
#[derive(Debug, Clone, Copy)]
pub struct LimitSpec {
    /// Telemetry channel the limit applies to (also the name `limit()` takes).
    pub channel: &'static str,
    /// Kind of the limit (what a breach means).
    pub kind: LimitKind,
    /// Hardware minimum: no patient profile or script can go below this.
    pub hw_min: f64,
    /// Hardware maximum.
    pub hw_max: f64,
    /// Where the hardware figure comes from.
    pub doc: &'static str,
}

/// An actuator output, clamped by the supervisor every tick.
#[derive(Debug, Clone, Copy)]
pub struct ActuatorSpec {
    /// Name; also published as a telemetry channel after clamping.
    pub name: &'static str,
    /// Unit of the command.
    pub unit: &'static str,
    /// Hardware magnitude limit: commands are clamped to ±max.
    pub max: f64,
    /// Where the figure comes from.
    pub doc: &'static str,
}

/// A motion primitive a script calls as a method (`knee.move_to(20.0, 10.0)`).
#[derive(Debug, Clone, Copy)]
pub struct PrimitiveSpec {
    /// Method name.
    pub name: &'static str,
    /// Argument names with units, e.g. `["target_deg", "duration_s"]`.
    pub args: &'static [&'static str],
    /// Modes in which the primitive may be called.
    pub modes: &'static [&'static str],
    /// What it does; whether it blocks.
    pub doc: &'static str,
    /// How far the motion ended from where it was sent: (reference
    /// channel, measured channel) pairs; the primitive returns the largest
    /// |reference − measured| at its end, and an end further off than
    /// `tolerance` is recorded. Empty for primitives that are not motions.
    pub tracking: &'static [(&'static str, &'static str)],
    /// The tracking error accepted at a motion's end, in the channels' unit.
    pub tolerance: f64,
    /// The parameter that caps the motion's speed (its ramp is slowed to
    /// it), in the tracked channels' unit per second; None if none does.
    pub speed_param: Option<&'static str>,
}

/// One condition of a device's safe state, on a telemetry column (a
/// measured channel, or an actuator's applied command): its magnitude stays
/// within `max`.
#[derive(Debug, Clone, Copy)]
pub struct RestSpec {
    /// Telemetry column (controller channel or actuator name).
    pub channel: &'static str,
    /// Largest magnitude in the safe state, in the column's unit.
    pub max: f64,
}

/// The device's protective stop: its safe state and the bound within which it
/// is reached (contract 4). "Reached" is decided by the supervisor from the
/// measured state alone: every [`RestSpec`] condition holds, without a
/// break, for `settle_s`; the safe state is reached at the start of that
/// interval, which must come within `bound_s` of the stop.
#[derive(Debug, Clone, Copy)]
pub struct StopSpec {
    /// The safe state, in words: what the device does and why it is safe.
    pub doc: &'static str,
    /// Time within which the safe state is reached, in seconds.
    pub bound_s: f64,
    /// How long the measured state must stay within `rest` to count as the
    /// safe state, in seconds.
    pub settle_s: f64,
    /// The measured conditions of the safe state (speeds near zero, commands
    /// within the safe-state limits). A condition on an actuator is also the
    /// limit its command is held to once the bound is missed.
    pub rest: &'static [RestSpec],
    /// How the device is lowered to its rest before its plant lets it go,
    /// where the plant asks for it (a gravity-loaded joint on hardware
    /// whose declared hold does not keep it): none for a device that has
    /// nothing to lower.
    pub park: Option<ParkSpec>,
}

/// The lowering of a device to its rest at the session's end (the park):
/// after the protective stop has reached its safe state, and only where the
/// plant will let the device go with nothing holding its load
/// ([`crate::device::Plant::park_before_end`]). At rest is decided, as the
/// safe state is, from the measured state alone: every `rest` condition
/// holds without a break for `settle_s`, within `bound_s` of the park's
/// start.
#[derive(Debug, Clone, Copy)]
pub struct ParkSpec {
    /// What the device does, at what speed, and where it ends.
    pub doc: &'static str,
    /// Longest the lowering may take, s.
    pub bound_s: f64,
    /// How long the rest conditions must hold without a break, s.
    pub settle_s: f64,
    /// The measured conditions of its rest (speed near zero, the load the
    /// device carries near zero: gravity holds the limb where it is).
    pub rest: &'static [RestSpec],
}

impl StopSpec {
    /// Longest a session goes on recording after a stop while waiting for
    /// the safe state, in seconds: the bound and the settling interval, and
    /// two seconds more to show what the device did.
    pub fn record_max_s(&self) -> f64 {
        self.bound_s + self.settle_s + 2.0
    }
}

/// Everything the engine knows about a device kind.
#[derive(Debug, Clone, Copy)]
pub struct DeviceSpec {
    /// Kind name (`knee`).
    pub kind: &'static str,
    /// One-line description and the paper it implements.
    pub doc: &'static str,
    /// Control rate in Hz.
    pub control_rate_hz: f64,
    /// Modes; the first is the mode at session start.
    pub modes: &'static [ModeSpec],
    /// Parameters.
    pub params: &'static [ParamSpec],
    /// Telemetry channels computed by the controller.
    pub channels: &'static [ChannelSpec],
    /// Envelope limits on telemetry channels.
    pub limits: &'static [LimitSpec],
    /// Actuator outputs.
    pub actuators: &'static [ActuatorSpec],
    /// Motion primitives.
    pub primitives: &'static [PrimitiveSpec],
    /// The protective stop.
    pub stop: StopSpec,
    /// Telemetry channels the live monitor charts for this device, each
    /// against its envelope limit when it has one (most important first).
    pub monitor: &'static [&'static str],
}

impl DeviceSpec {
    /// Index of a parameter by name.
    pub fn param_index(&self, name: &str) -> Option<usize> {
        self.params.iter().position(|p| p.name == name)
    }
    /// Index of a telemetry channel by name (controller channels, then actuators).
    pub fn channel_index(&self, name: &str) -> Option<usize> {
        self.channels
            .iter()
            .position(|c| c.name == name)
            .or_else(|| {
                self.actuators
                    .iter()
                    .position(|a| a.name == name)
                    .map(|i| i + self.channels.len())
            })
    }
    /// Index of a mode by name.
    pub fn mode_index(&self, name: &str) -> Option<usize> {
        self.modes.iter().position(|m| m.name == name)
    }
    /// Index of a limit by channel name.
    pub fn limit_index(&self, channel: &str) -> Option<usize> {
        self.limits.iter().position(|l| l.channel == channel)
    }
    /// Index of a primitive by name.
    pub fn primitive_index(&self, name: &str) -> Option<usize> {
        self.primitives.iter().position(|p| p.name == name)
    }
    /// Total telemetry channels: controller channels followed by actuator outputs.
    pub fn telemetry_len(&self) -> usize {
        self.channels.len() + self.actuators.len()
    }
    /// Name and unit of telemetry column `i` (controller channels, then actuators).
    pub fn telemetry_column(&self, i: usize) -> (&'static str, &'static str, u8) {
        if i < self.channels.len() {
            let c = &self.channels[i];
            (c.name, c.unit, c.decimals)
        } else {
            let a = &self.actuators[i - self.channels.len()];
            (a.name, a.unit, 3)
        }
    }
    /// The value limit `limit`'s channel takes in the device's safe state,
    /// where the kind alone decides it, with why: 0 for a speed (a stop
    /// ends at rest) and for a channel with a rest condition (the balance's
    /// interaction force, the MoonWalker's centred cart). None for a
    /// position a stop holds wherever it is measured, and for a load that
    /// the body or a passive part carries at rest (the knee's interaction
    /// torque under gravity, the MoonWalker's balancer force): there the
    /// measured value decides.
    pub fn safe_state_value(&self, limit: usize) -> Option<(f64, &'static str)> {
        let l = self.limits.get(limit)?;
        if self.stop.rest.iter().any(|r| r.channel == l.channel) {
            return Some((0.0, "its rest condition"));
        }
        match l.kind {
            LimitKind::Speed => Some((0.0, "a stop ends at rest")),
            LimitKind::Position | LimitKind::Load => None,
        }
    }

    /// Why a window `min .. max` on limit `limit` cannot be in force: it
    /// excludes the value the channel takes in the device's safe state
    /// ([`DeviceSpec::safe_state_value`]), so a protective stop would either
    /// breach it or have to move the device into it — and a stop never
    /// moves a device towards anything (contract 4). None when it may be.
    pub fn window_excludes_safe_state(&self, limit: usize, min: f64, max: f64) -> Option<String> {
        let (v, why) = self.safe_state_value(limit)?;
        if (min..=max).contains(&v) {
            return None;
        }
        let l = &self.limits[limit];
        let unit = self
            .channel_index(l.channel)
            .map_or("", |i| self.telemetry_column(i).1);
        Some(format!(
            "the window {min} .. {max} {unit} excludes {} = {v} {unit}, where the {}'s safe state puts it ({why}); a window must contain it",
            l.channel, self.kind
        ))
    }

    /// Comma-separated list of names, for error messages.
    pub fn names<T>(items: &[T], name: impl Fn(&T) -> &'static str) -> String {
        items.iter().map(name).collect::<Vec<_>>().join(", ")
    }
}

/// A device kind with nothing in it (placeholder for empty snapshots).
pub static EMPTY_SPEC: DeviceSpec = DeviceSpec {
    kind: "none",
    doc: "",
    control_rate_hz: 1000.0,
    modes: &[],
    params: &[],
    channels: &[],
    limits: &[],
    actuators: &[],
    primitives: &[],
    stop: StopSpec {
        doc: "",
        bound_s: 0.0,
        settle_s: 0.0,
        rest: &[],
        park: None,
    },
    monitor: &[],
};

/// The session's devices, by name and spec: what the recorder, the report
/// and the monitor need to turn indexes into names, columns and text.
#[derive(Debug, Clone)]
pub struct SessionDevices {
    /// Session devices: name and spec.
    pub devices: Vec<(String, &'static DeviceSpec)>,
}

impl SessionDevices {
    /// Total telemetry columns after `t`.
    pub fn width(&self) -> usize {
        self.devices.iter().map(|(_, s)| s.telemetry_len()).sum()
    }

    /// The CSV header line.
    pub fn header(&self) -> String {
        let mut h = String::from("t[s]");
        for (name, spec) in &self.devices {
            for i in 0..spec.telemetry_len() {
                let (c, u, _) = spec.telemetry_column(i);
                h.push_str(&format!(",{name}.{c}[{u}]"));
            }
        }
        h
    }

    /// Device `i`: its name in the protocol and its spec.
    pub fn dev(&self, i: usize) -> (&str, &'static DeviceSpec) {
        let (n, s) = &self.devices[i];
        (n.as_str(), s)
    }
}
