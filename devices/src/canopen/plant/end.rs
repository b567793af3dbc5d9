//! The plant's end: each drive left in its end state, as its rig's hold
//! gives it, read back; a drive handed to a hold that keeps its load
//! watched holding; every node stopped.

use thera_canopen::cia402::{self, State as PowerState};
use thera_canopen::nmt::Command as Nmt;
use thera_canopen::sdo::Address;
use thera_engine::device::PlantEnd;

use thera_canopen::transport::Transport;

use super::super::{SafeEnd, Target};
use super::{rpdo, CanopenPlant};

/// How long a drive handed over to a hold that keeps its load (a brake,
/// the drive's own) is watched at the session's end, s.
pub const HANDOVER_S: f64 = 0.1;

impl CanopenPlant {
    /// The end state of drive `k` of the scaling: the map's, as the
    /// drive's declared hold gives it.
    pub(super) fn end_of(&self, k: usize) -> SafeEnd {
        self.map.end.with(self.scaling.drives[k].2.hold)
    }

    /// Leave each drive in its end state: the targets for it (zero effort
    /// when released; the last command, and a positioning drive's measured
    /// position, when held), a last SYNC, then each drive's controlword by
    /// SDO and its statusword read back; a drive handed over to a hold
    /// that keeps its load (a brake, the drive's own) is then watched for
    /// [`HANDOVER_S`] of SYNCs, its measured position within its axis's
    /// [`Axis::held_within`]; every node then stopped. Whether each drive
    /// reached the state is what it reported and what was measured.
    pub(super) fn end(&mut self) -> PlantEnd {
        self.finished = true;
        let hold: Vec<f64> = self
            .map
            .actuators
            .iter()
            .zip(&self.last_command)
            .map(|((_, t), last)| match t {
                Target::Effort { drive } => {
                    let k = self.scaling.drives.iter().position(|(n, _, _)| n == drive);
                    if k.map(|k| self.end_of(k)) == Some(SafeEnd::Released) {
                        0.0
                    } else {
                        *last
                    }
                }
                Target::Position { drive } => self
                    .map
                    .position_sensor(drive)
                    .map_or(*last, |s| self.sensors[s]),
            })
            .collect();
        for g in &self.groups {
            if let Some(f) = rpdo(g, &self.layouts, &self.scaling, &hold) {
                let _ = self.master.bus().send(&f);
            }
        }
        let _ = self.master.sync();
        let mut reached = true;
        let mut said = Vec::new();
        // The drives handed to a hold that keeps the load: (drive, position
        // at the handover).
        let mut held = Vec::new();
        for li in 0..self.layouts.len() {
            let (node, Some(k)) = (self.layouts[li].node, self.layouts[li].drive) else {
                continue;
            };
            let end = self.end_of(k);
            let (command, wanted) = (end.command(), end.state());
            let wrote = self.master.write(
                node,
                Address::new(cia402::CONTROLWORD, 0),
                &command.word().to_le_bytes(),
            );
            let state = wrote.and_then(|()| self.master.power_state(node));
            match state {
                Ok((_, Some(s))) if s == wanted => {
                    said.push(format!("node {node} {}", s.name()));
                    // The end state is the drive's own now: its watch on
                    // the master's heartbeat, which stops with the session,
                    // is turned off. A drive not seen in it keeps the watch,
                    // and takes its abort option once the heartbeat stops.
                    let _ = self.master.unwatch_master(node);
                    if self.scaling.drives[k].2.hold.holds() {
                        held.push((k, self.position_of(k)));
                    }
                }
                // A released drive found in Fault has its power stage off
                // as asked: released all the same (a brake, if any, closed
                // and watched below); it keeps its watch on the master.
                Ok((sw, Some(PowerState::Fault))) if end == SafeEnd::Released => {
                    said.push(format!(
                        "node {node} in Fault (statusword {sw:#06x}): power stage off, released"
                    ));
                    if self.scaling.drives[k].2.hold.holds() {
                        held.push((k, self.position_of(k)));
                    }
                }
                Ok((sw, s)) => {
                    reached = false;
                    said.push(format!(
                        "node {node} {} (statusword {sw:#06x}) where {} was asked",
                        s.map_or("in no state of the profile", PowerState::name),
                        wanted.name()
                    ));
                }
                Err(e) => {
                    reached = false;
                    said.push(format!("node {node} not read back: {e}"));
                }
            }
        }
        if !held.is_empty() {
            let cycles = (HANDOVER_S * 1e6 / self.dt_us).ceil() as usize;
            let mut moved = vec![0.0f64; held.len()];
            for _ in 0..cycles {
                self.tick += 1;
                let now_us = (self.tick as f64 * self.dt_us).round() as u64;
                self.master.bus().set_now(now_us);
                if self.master.sync().is_err() {
                    break;
                }
                self.collect();
                for ((k, at), m) in held.iter().zip(moved.iter_mut()) {
                    if let (Some(p), Some(at)) = (self.position_of(*k), at) {
                        *m = m.max((p - at).abs());
                    }
                }
            }
            for ((k, at), m) in held.iter().zip(&moved) {
                let (name, axis, d) = self.scaling.drives[*k];
                let within = axis.held_within();
                let unit = axis.unit();
                if at.is_none() {
                    continue;
                }
                if *m > within {
                    reached = false;
                    said.push(format!(
                        "{name} (node {}) not held by its {}: moved {m:.3} {unit} within {HANDOVER_S} s of the handover (at most {within} {unit})",
                        d.node,
                        d.hold.key()
                    ));
                } else {
                    said.push(format!(
                        "{name} held by its {}: moved {m:.3} {unit} in {HANDOVER_S} s",
                        d.hold.key()
                    ));
                }
            }
        }
        for l in &self.layouts {
            let _ = self.master.nmt(Nmt::Stop, l.node);
        }
        if self.superseded > 0 {
            said.push(format!(
                "{} late TPDO samples were superseded by newer ones in their tick (a backlog caught up)",
                self.superseded
            ));
        }
        PlantEnd {
            reached,
            what: format!("{}; nodes stopped", said.join(", ")),
        }
    }

    /// The measured position of drive `k` (none when no sensor is its
    /// position).
    fn position_of(&self, k: usize) -> Option<f64> {
        self.map
            .position_sensor(self.scaling.drives[k].0)
            .map(|s| self.sensors[s])
    }
}
