//! The loopback bus of a dry-run on CANopen: simulated drive nodes with the
//! kind's simulated body behind them, served in step with the master — a
//! frame sent is answered at once, so a dry-run through the whole CANopen
//! path stays deterministic in virtual time. On SYNC each enabled drive's
//! target torque moves the body for one control period, and the body's
//! measured state, in drive units, is what the TPDOs then carry.
//!
//! A drive whose power stage is not in Operation enabled holds its axis as
//! its rig declares ([`Hold`]): in Quick stop active the drive's own
//! position loop holds it; with the power stage off a brake holds it (a
//! stiff spring and damper about where it closed, up to [`BRAKE_SHARE`]
//! times the motor's rated effort), dynamic braking damps it (−k·ω from
//! the motor's kt²/R), and with none it is free. A positioning axis (the
//! ankle's legs) has a body that takes positions, not efforts: it stays
//! where it is, whatever holds it. When the master is gone (a drive lost
//! its heartbeat, or the session's end stopped every node, and none is
//! enabled any more), the body goes on moving on the wall clock
//! ([`SimulatedBus::idle`]), so what the axes do without Thera is measured
//! ([`SimulatedBus::motion`]).

use std::collections::VecDeque;
use std::time::Duration;

use thera_canopen::cia402::State as PowerState;
use thera_canopen::drive::{obj, DriveNode};
use thera_canopen::drive_sim::{DriveSim, Fault};
use thera_canopen::frame::Frame;
use thera_canopen::nmt;
use thera_canopen::sdo::Address;
use thera_canopen::transport::{Transport, TransportError};
use thera_engine::device::{Activity, DeviceError};
use thera_engine::rig::Hold;

use super::bus::PlantBus;
use super::layout::{layout, NodeLayout};
use super::scaling::{self, Scaling};
use super::{Axis, Map, SimulatedPlant, Target};

/// A simulated brake's (and a drive's own hold's) stiffness and damping:
/// 2000 Nm/rad and 20 Nm·s/rad on a joint (in Nm per deg and per deg/s), 20
/// kN/m and 500 N·s/m on a linear axis.
fn hold_gains(axis: Axis) -> (f64, f64) {
    match axis {
        Axis::Rotary => (2000.0_f64.to_radians(), 20.0_f64.to_radians()),
        Axis::Linear => (20_000.0, 500.0),
    }
}

/// The time constant of the speed [`Motion`] reports, s.
pub const SPEED_FILTER_S: f64 = 0.02;

/// The effort a simulated brake holds, in rated efforts of the motor.
pub const BRAKE_SHARE: f64 = 3.0;

/// What the axes did since [`SimulatedBus::mark`]: per drive, the largest
/// distance from where it was and the fastest it went.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    /// Seconds of body motion since the mark.
    pub elapsed_s: f64,
    /// Per drive: its name, axis, the largest |position − marked| and the
    /// largest |speed| low-passed over [`SPEED_FILTER_S`] (unit, unit/s).
    pub drives: Vec<(&'static str, Axis, f64, f64)>,
}

impl Motion {
    /// In a line.
    pub fn describe(&self) -> String {
        self.drives
            .iter()
            .map(|(name, axis, moved, speed)| {
                format!(
                    "{name} moved at most {moved:.3} {u}, at most {speed:.2} {u}/s, in {:.3} s",
                    self.elapsed_s,
                    u = axis.unit()
                )
            })
            .collect::<Vec<_>>()
            .join("; ")
    }
}

/// Simulated drive and I/O nodes and the body behind them, on one
/// in-process bus (with the faults injected into each node, by node id).
pub struct SimulatedBus {
    map: &'static Map,
    scaling: Scaling,
    layouts: Vec<NodeLayout>,
    sims: Vec<DriveSim>,
    body: SimulatedPlant,
    dt: f64,
    sensors: Vec<f64>,
    command: Vec<f64>,
    queue: VecDeque<Frame>,
    /// Per drive: its position after the last period.
    last: Vec<Option<f64>>,
    /// Per drive: its speed over the last period (what dynamic braking
    /// damps).
    speed: Vec<f64>,
    /// Per drive: its speed low-passed over [`SPEED_FILTER_S`] (the
    /// measured sensor's noise makes one period's difference tens of
    /// units a second), what [`Motion`] reports.
    smooth: Vec<f64>,
    /// Per drive: where its hold (a brake, or the drive's own) closed,
    /// while it is closed.
    held_at: Vec<Option<f64>>,
    /// Wall time given to [`idle`](Self::idle) not yet moved, s.
    idle_s: f64,
    /// The mark of [`motion`](Self::motion): the positions then, and what
    /// was moved and measured since.
    mark: Option<(Vec<Option<f64>>, Motion)>,
}

impl SimulatedBus {
    /// The nodes of `scaling`'s drives and inputs with `body` behind them,
    /// one SYNC every `dt` s, each node's heartbeat every `heartbeat_ms`.
    pub fn new(
        map: &'static Map,
        scaling: &Scaling,
        mut body: SimulatedPlant,
        dt: f64,
        heartbeat_ms: u16,
        faults: &[(u8, Fault)],
    ) -> Result<SimulatedBus, DeviceError> {
        let layouts = layout(map, scaling)?;
        let sims = layouts
            .iter()
            .map(|l| {
                let mine: Vec<Fault> = faults
                    .iter()
                    .filter(|(n, _)| *n == l.node)
                    .map(|(_, f)| *f)
                    .collect();
                let seed = u64::from(l.node);
                match l.drive {
                    Some(k) => {
                        let mut sim = DriveSim::new(l.node, dt, heartbeat_ms, &mine, seed);
                        sim.set_counts_per_rev(scaling.drives[k].2.counts_per_rev.round() as i32);
                        sim
                    }
                    None => DriveSim::io(l.node, dt, heartbeat_ms, &mine, seed),
                }
            })
            .collect();
        let mut sensors = vec![0.0; map.sensors.len()];
        // The state the session starts from.
        body.sense(&mut sensors);
        let mut bus = SimulatedBus {
            map,
            scaling: scaling.clone(),
            layouts,
            sims,
            body,
            dt,
            sensors,
            command: vec![0.0; map.actuators.len()],
            queue: VecDeque::new(),
            last: Vec::new(),
            speed: Vec::new(),
            smooth: Vec::new(),
            held_at: Vec::new(),
            idle_s: 0.0,
            mark: None,
        };
        bus.last = (0..bus.scaling.drives.len())
            .map(|k| bus.position_of(k))
            .collect();
        bus.speed = vec![0.0; bus.scaling.drives.len()];
        bus.smooth = vec![0.0; bus.scaling.drives.len()];
        bus.held_at = vec![None; bus.scaling.drives.len()];
        bus.publish();
        Ok(bus)
    }

    /// The body's measured state into the nodes' dictionaries.
    fn publish(&mut self) {
        for (l, sim) in self.layouts.iter().zip(self.sims.iter_mut()) {
            if let Some(k) = l.drive {
                let (name, axis, d) = self.scaling.drives[k];
                let counts = self
                    .map
                    .position_sensor(name)
                    .map(|s| scaling::counts(&d, axis, self.sensors[s]));
                if let Some(c) = counts {
                    if let Some(emcy) = sim.set_actual(c, 0, 0) {
                        self.queue.push_back(emcy);
                    }
                }
            }
            let index = if l.is_io() {
                obj::ANALOGUE_INPUTS
            } else {
                obj::AUX_INPUTS
            };
            for (s, input) in &l.inputs {
                let raw = scaling::input_raw(&self.scaling.inputs[s], self.sensors[*s], l.is_io());
                sim.node()
                    .dictionary()
                    .set_number(Address::new(index, *input), i64::from(raw));
            }
        }
    }

    /// The body's measured position of drive `k` (none when no sensor is
    /// its position).
    fn position_of(&self, k: usize) -> Option<f64> {
        self.map
            .position_sensor(self.scaling.drives[k].0)
            .map(|s| self.sensors[s])
    }

    /// One control period: each enabled drive's target applied to the
    /// body, each other drive's axis held as its hold says (see the module
    /// doc), its state measured and published, the nodes' heartbeats and
    /// events.
    fn cycle(&mut self) {
        self.move_body();
        for sim in &mut self.sims {
            let frames = sim.tick();
            self.queue.extend(frames);
        }
    }

    /// The body moved one control period under the drives' targets and
    /// holds, and its measured state published.
    fn move_body(&mut self) {
        for (l, sim) in self.layouts.iter().zip(self.sims.iter_mut()) {
            let (Some(k), Some((target, a))) = (l.drive, l.target) else {
                continue;
            };
            let (_, axis, d) = self.scaling.drives[k];
            let power = sim.node().power_state();
            let od = sim.node().dictionary();
            let here = self
                .map
                .position_sensor(self.scaling.drives[k].0)
                .map(|s| self.sensors[s]);
            // Held: by the drive's own loop in Quick stop active, by a
            // brake with the power stage off.
            let holding = match power {
                PowerState::OperationEnabled => false,
                PowerState::QuickStopActive => true,
                _ => d.hold == Hold::Brake,
            };
            if holding {
                if self.held_at[k].is_none() {
                    self.held_at[k] = here;
                }
            } else {
                self.held_at[k] = None;
            }
            self.command[a] = match target {
                Target::Effort { .. } if power == PowerState::OperationEnabled => {
                    let pm = od
                        .get_number(Address::new(obj::TARGET_TORQUE, 0))
                        .unwrap_or(0);
                    scaling::effort(&d, axis, pm as i16)
                }
                Target::Effort { .. } => {
                    let speed = self.speed[k];
                    match (self.held_at[k], here, d.hold) {
                        (Some(at), Some(p), _) => {
                            let (stiff, damp) = hold_gains(axis);
                            let most = BRAKE_SHARE * scaling::rated_effort(&d, axis);
                            (-stiff * (p - at) - damp * speed).clamp(-most, most)
                        }
                        (None, _, Hold::DynamicBraking { motor_damping_nms }) => {
                            -scaling::damping(&d, axis, motor_damping_nms) * speed
                        }
                        _ => 0.0,
                    }
                }
                Target::Position { .. } if power == PowerState::OperationEnabled => {
                    let c = od
                        .get_number(Address::new(obj::TARGET_POSITION, 0))
                        .unwrap_or(0);
                    scaling::position(&d, axis, c as i32)
                }
                Target::Position { .. } => here.unwrap_or(0.0),
            };
        }
        self.body.actuate(&self.command, self.dt);
        let status = self.body.sense(&mut self.sensors);
        self.publish();
        for k in 0..self.last.len() {
            let now = self.position_of(k);
            if let (Some(p), Some(q)) = (now, self.last[k]) {
                self.speed[k] = (p - q) / self.dt;
                let a = self.dt / (SPEED_FILTER_S + self.dt);
                self.smooth[k] += (self.speed[k] - self.smooth[k]) * a;
            }
            if let (Some((at, m)), Some(p)) = (self.mark.as_mut(), now) {
                if let (Some(a), Some(e)) = (at[k], m.drives.get_mut(k)) {
                    e.2 = e.2.max((p - a).abs());
                    e.3 = e.3.max(self.smooth[k].abs());
                }
            }
            self.last[k] = now;
        }
        if let Some((_, m)) = self.mark.as_mut() {
            m.elapsed_s += self.dt;
        }
        if status.fault.is_some() {
            // The body's own fault: the drives fault with a device
            // hardware error, and say so by EMCY.
            for (l, sim) in self.layouts.iter().zip(self.sims.iter_mut()) {
                if !l.is_io() {
                    let f = sim.node().fault(0x5000);
                    self.queue.push_back(f);
                }
            }
        }
    }

    /// From now on, measure what the axes do (how far from here, how
    /// fast): the master's loss, in `thera drive-sim`.
    pub fn mark(&mut self) {
        let at = (0..self.scaling.drives.len())
            .map(|k| self.position_of(k))
            .collect();
        let drives = self
            .scaling
            .drives
            .iter()
            .map(|(name, axis, _)| (*name, *axis, 0.0, 0.0))
            .collect();
        self.mark = Some((
            at,
            Motion {
                elapsed_s: 0.0,
                drives,
            },
        ));
    }

    /// What the axes did since [`mark`](Self::mark) (none before it).
    pub fn motion(&self) -> Option<&Motion> {
        self.mark.as_ref().map(|(_, m)| m)
    }
}

impl SimulatedBus {
    /// `elapsed` of the wall clock with no SYNC (`thera drive-sim` when a
    /// master has gone quiet, or is gone): each node's timers run — a
    /// drive watching the master's heartbeat takes its abort connection
    /// option once that has been silent too long — and the frames they give
    /// are queued; once the master is gone (a drive lost its heartbeat, or
    /// the session's end stopped every node) and no drive is in Operation
    /// enabled, the body moves on, one control period for each that
    /// passed, as the drives' holds make it.
    pub fn idle(&mut self, elapsed: Duration) {
        let us = u64::try_from(elapsed.as_micros()).unwrap_or(u64::MAX);
        // The master's SYNCs pace the body while it is there (quiet
        // before its first tick, say); once it is gone — a drive lost its
        // heartbeat, or its orderly end stopped every node — and no drive
        // is enabled any more, the axes move on the wall clock.
        let enabled = self
            .sims
            .iter_mut()
            .any(|s| s.node().power_state() == PowerState::OperationEnabled);
        let lost = self
            .sims
            .iter_mut()
            .any(|s| s.node().heartbeat_lost().is_some());
        let ended = self
            .sims
            .iter_mut()
            .all(|s| s.node().nmt_state() == nmt::State::Stopped);
        if enabled || !(lost || ended) {
            self.idle_s = 0.0;
        } else {
            self.idle_s += elapsed.as_secs_f64();
        }
        while self.idle_s >= self.dt {
            self.idle_s -= self.dt;
            self.move_body();
        }
        for sim in &mut self.sims {
            let frames = sim.idle(us);
            self.queue.extend(frames);
        }
    }

    /// The simulated nodes, drives first, as the device's layout orders
    /// them.
    pub fn nodes(&mut self) -> impl Iterator<Item = &mut DriveNode> {
        self.sims.iter_mut().map(DriveSim::node)
    }
}

impl Transport for SimulatedBus {
    fn send(&mut self, frame: &Frame) -> Result<(), TransportError> {
        if frame.id() == nmt::SYNC_ID && !frame.is_remote() {
            self.cycle();
        }
        for sim in &mut self.sims {
            let answers = sim.on_frame(frame);
            self.queue.extend(answers);
        }
        Ok(())
    }

    fn recv(&mut self, _timeout: Duration) -> Result<Option<Frame>, TransportError> {
        Ok(self.queue.pop_front())
    }
}

impl PlantBus for SimulatedBus {
    fn set_activity(&mut self, activity: Activity) {
        self.body.set_activity(activity);
    }
    fn is_simulated(&self) -> bool {
        true
    }
}
