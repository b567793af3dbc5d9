//! thera-engine: the session runtime of Thera. It defines the device contract
//! and runs sessions: clocks, the safety supervisor, the Rhai script host and
//! the recording. It knows no device by name; `thera-devices` implements the
//! traits defined here.
//!
//! | module | what it holds |
//! |--------|---------------|
//! | [`spec`] | static descriptions of device kinds: modes, parameters, channels, limits; a session's devices by name |
//! | [`capacity`] | the capacities (`MAX_*`) of the control path's fixed-size arrays |
//! | [`device`] | the `Controller` / `Plant` / `DeviceKind` / `Registry` traits |
//! | [`envelope`] | the envelope in force: hardware ∩ patient ∩ protocol, narrowed never widened |
//! | [`supervisor`] | the per-tick safety supervisor (SAFE-001…013) |
//! | [`control`] | the control loop stepping every device with the supervisor between |
//! | [`clock`] | real-time pacing, the stopwatch, wall-clock stamps (only place that reads the wall clock) |
//! | [`doctor`] | what the host gives a real-time loop: its checks, their fixes, the wake-up probe, the verdict |
//! | [`latency`] | wake-up lateness histograms of the real-time loops (logarithmic buckets, no allocation) |
//! | [`script`] | the sandboxed Rhai host, generic over its backend, and the script API |
//! | [`condition`] | `wait_until` conditions of the common shape, evaluated natively |
//! | [`event`] | the event model (what a session records happening), in words and as recorded fields |
//! | [`rows`] | telemetry rows in pooled blocks, and the messages the control path sends the recorder |
//! | [`record`] | session directories: the manifest's atomic writes and the recorder thread |
//! | [`error`] | what stops a session before anything moves (`SessionError`) |
//! | [`prepare`] | a session prepared: options, the protocol read and checked, the patient's envelope |
//! | [`session`] | a session run, from the prepared protocol to the final protective stop: manifest, recording, the virtual-time and real-time backends |
//! | [`outcome`] | how a session ended: outcome code, words, exit code |
//! | [`report`] | the dry-run report: verdict, devices and their limits, safety lines, phases, log; the session page (HTML with SVG plots) of a recording |
//! | [`patient`] | patient profiles |
//! | [`trial`] | virtual trials: a protocol dry-run across a population of simulated patients, and its report |
//! | [`rig`] | rig files: the plant of each session device (simulated, or CANopen drives with their scaling) |
//! | [`rng`] | deterministic random numbers for simulated bodies |
//! | [`math`] | the transcendental functions (pure Rust `libm`): the same bits on every host |
//! | [`sha256`] | the SHA-256 of a protocol source, recorded in the manifest |

pub mod capacity;
pub mod clock;
pub mod condition;
pub mod control;
pub mod device;
pub mod doctor;
pub mod envelope;
pub mod error;
pub mod event;
pub mod latency;
pub mod math;
pub mod outcome;
pub mod patient;
pub mod prepare;
pub mod record;
pub mod report;
pub mod rig;
pub mod rng;
pub mod rows;
pub mod script;
pub mod session;
pub mod sha256;
pub mod spec;
pub mod supervisor;
pub mod trial;
