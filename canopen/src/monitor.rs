//! What the master watches on the bus besides its own transfers (CiA 301
//! §7.2.8.3 and §7.2.7): each node's heartbeat against its consumer time,
//! and emergencies. Time is counted in the caller's ticks (control ticks,
//! in virtual or real time alike), never read from a clock.

use crate::frame::Frame;
use crate::nmt::{Emergency, State};

/// One node's heartbeat as the master last saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Watched {
    /// The node.
    pub node: u8,
    /// Ticks without a heartbeat after which the node counts as lost.
    pub timeout_ticks: u64,
    /// The tick of its last heartbeat (or of the start of watching).
    pub last_seen: u64,
    /// The state it last reported.
    pub state: Option<State>,
}

/// What the bus said that the session must act on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Alarm {
    /// No heartbeat from `node` for longer than its consumer time.
    HeartbeatLost {
        /// The node.
        node: u8,
        /// Ticks since its last heartbeat.
        silent_ticks: u64,
    },
    /// `node` reported a state other than operational while it should be.
    LeftOperational {
        /// The node.
        node: u8,
        /// What it reported.
        state: State,
    },
    /// An emergency other than "error reset".
    Emergency(Emergency),
}

/// The heartbeat consumer and EMCY consumer of one bus.
#[derive(Debug, Clone, Default)]
pub struct BusMonitor {
    nodes: Vec<Watched>,
    lost: Vec<u8>,
}

impl BusMonitor {
    /// Watch nothing yet.
    pub fn new() -> BusMonitor {
        BusMonitor::default()
    }

    /// Watch `node`'s heartbeat from tick `now`, lost after `timeout_ticks`
    /// without one (CiA 301 consumer heartbeat time).
    pub fn watch(&mut self, node: u8, timeout_ticks: u64, now: u64) {
        self.nodes.retain(|w| w.node != node);
        self.nodes.push(Watched {
            node,
            timeout_ticks,
            last_seen: now,
            state: None,
        });
    }

    /// The nodes watched.
    pub fn watched(&self) -> &[Watched] {
        &self.nodes
    }

    /// Take one frame seen at tick `now`; an alarm if it is one.
    pub fn on_frame(&mut self, frame: &Frame, now: u64) -> Option<Alarm> {
        if let Some((node, state)) = State::parse_heartbeat(frame) {
            let w = self.nodes.iter_mut().find(|w| w.node == node)?;
            w.last_seen = now;
            w.state = Some(state);
            return (state != State::Operational).then_some(Alarm::LeftOperational { node, state });
        }
        let e = Emergency::parse(frame)?;
        (e.code != 0).then_some(Alarm::Emergency(e))
    }

    /// The first node whose heartbeat is overdue at tick `now` (reported
    /// once per loss).
    pub fn check(&mut self, now: u64) -> Option<Alarm> {
        for w in &self.nodes {
            let silent = now.saturating_sub(w.last_seen);
            if silent > w.timeout_ticks && !self.lost.contains(&w.node) {
                self.lost.push(w.node);
                return Some(Alarm::HeartbeatLost {
                    node: w.node,
                    silent_ticks: silent,
                });
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_silent_node_is_lost_once_and_an_emergency_is_raised() {
        let mut m = BusMonitor::new();
        m.watch(2, 250, 0);
        m.watch(3, 250, 0);
        for t in (0..=1000).step_by(100) {
            assert_eq!(m.on_frame(&State::Operational.heartbeat(2), t), None);
            if t <= 200 {
                m.on_frame(&State::Operational.heartbeat(3), t);
            }
            let alarm = m.check(t);
            if t == 500 {
                assert_eq!(
                    alarm,
                    Some(Alarm::HeartbeatLost {
                        node: 3,
                        silent_ticks: 300
                    })
                );
            } else {
                assert_eq!(
                    alarm, None,
                    "t = {t}: node 2 is alive, node 3 reported once"
                );
            }
        }
        assert_eq!(
            m.on_frame(&State::PreOperational.heartbeat(2), 1100),
            Some(Alarm::LeftOperational {
                node: 2,
                state: State::PreOperational
            })
        );
        let e = Emergency {
            node: 2,
            code: 0x7305,
            register: 0x01,
            data: [0; 5],
        };
        assert_eq!(m.on_frame(&e.frame(), 1200), Some(Alarm::Emergency(e)));
        let reset = Emergency { code: 0, ..e };
        assert_eq!(
            m.on_frame(&reset.frame(), 1300),
            None,
            "an error reset is no alarm"
        );
        assert_eq!(
            m.on_frame(&State::Operational.heartbeat(9), 1300),
            None,
            "an unwatched node"
        );
    }
}
