//! thera-canopen: Thera's CANopen layer, for driving CiA 402 servo drives.
//! Every protocol here is an I/O-free core — frames in, frames out — so each
//! state machine is tested without a bus; the transports carry the frames.
//!
//! | module | what it holds |
//! |--------|---------------|
//! | [`frame`] | classic CAN frames, checked when made |
//! | [`nmt`] | NMT commands, heartbeats and boot-up, SYNC, EMCY (CiA 301) |
//! | [`sdo`] | the SDO client and server: expedited and segmented, abort codes (CiA 301) |
//! | [`pdo`] | PDO mapping entries, the configuration sequence, packing values (CiA 301) |
//! | [`od`] | an object dictionary: types, access, limits, the PDO write rules, its EDS (CiA 306) |
//! | [`cia402`] | the drive profile's power state machine, controlword, statusword, modes (CiA 402) |
//! | [`drive`] | a simulated CiA 402 drive node: its dictionary (and EDS), NMT, SDO, PDOs, power states |
//! | [`drive_sim`] | a simulated drive with its heartbeat and injected faults, in the caller's ticks |
//! | [`master`] | the master's services: SDO, boot-up, PDO configuration read back, modes, enabling by the statusword |
//! | [`monitor`] | the heartbeat and EMCY consumers, in the caller's ticks |
//! | [`transport`] | the transport trait and the in-process loopback bus |
//! | [`slcan`] | the Lawicel ASCII protocol of USB–CAN serial adapters |
//! | [`serial`] | slcan on a serial line: the host's transport and a pseudo-terminal adapter |
//! | [`candump`] | candump log lines and the frame log writer |
//! | `socketcan` | Linux's CAN sockets as a transport (the `socketcan` feature) |
//!
//! Nothing here reads a clock: timeouts are the transport's, and a log's
//! time stamps are given by the caller (session time in a dry-run). The
//! only I/O is in [`transport`], [`serial`] and `socketcan`.

pub mod candump;
pub mod cia402;
pub mod drive;
pub mod drive_sim;
pub mod frame;
pub mod master;
pub mod monitor;
pub mod nmt;
pub mod od;
pub mod pdo;
pub mod sdo;
pub mod serial;
pub mod slcan;
#[cfg(all(feature = "socketcan", target_os = "linux"))]
pub mod socketcan;
pub mod transport;
