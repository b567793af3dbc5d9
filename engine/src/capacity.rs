//! The capacities of the fixed-size arrays the control path works in (no
//! allocation per tick): how many devices a session, and how many channels,
//! parameters, actuators, sensors, limits, notices and primitive arguments a
//! device may have. Every `MAX_*` of that kind lives here; the device
//! contract, the envelope, the supervisor and the recorder use them.

/// Most telemetry columns one device may publish (controller channels plus actuators).
pub const MAX_CHANNELS: usize = 32;
/// Most parameters one device may declare.
pub const MAX_PARAMS: usize = 24;
/// Most actuator outputs one device may have.
pub const MAX_ACTUATORS: usize = 4;
/// Most raw sensor values one plant may report.
pub const MAX_SENSORS: usize = 16;
/// Most arguments of a motion primitive.
pub const MAX_ARGS: usize = 4;
/// Most envelope limits one device may declare.
pub const MAX_LIMITS: usize = 12;
/// Most notices a controller may raise in one tick.
pub const MAX_NOTICES: usize = 4;
/// Most devices in one session.
pub const MAX_DEVICES: usize = 4;
