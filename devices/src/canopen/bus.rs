//! The bus a CANopen plant runs on: a transport (the loopback bus with
//! its simulated nodes, an slcan adapter, a SocketCAN interface), and what
//! only the simulated one has — the body's activity. Its own module, so
//! that the plant and the frame log that wraps its bus both depend on it
//! and not on each other.

use thera_canopen::transport::Transport;
use thera_engine::device::Activity;

/// A bus a CANopen plant runs on: a transport, and — for the loopback bus
/// with simulated nodes — the simulated body's activity.
pub trait PlantBus: Transport {
    /// What the patient is doing (the simulated body behind simulated
    /// nodes; nothing on hardware).
    fn set_activity(&mut self, _activity: Activity) {}
    /// The drives' side is simulated.
    fn is_simulated(&self) -> bool;
}

impl<T: PlantBus + ?Sized> PlantBus for Box<T> {
    fn set_activity(&mut self, activity: Activity) {
        (**self).set_activity(activity)
    }
    fn is_simulated(&self) -> bool {
        (**self).is_simulated()
    }
}

/// A plant bus that can move to the control thread.
pub trait PlantBusSend: PlantBus + Send {}
impl<T: PlantBus + Send + ?Sized> PlantBusSend for T {}
