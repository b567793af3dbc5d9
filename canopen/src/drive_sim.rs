//! A simulated drive as `thera drive-sim` runs it: a [`DriveNode`] with its
//! heartbeat produced on time and the faults a bring-up or a test injects —
//! the heartbeat stopping, an emergency, the fault bit, a frozen encoder, a
//! drive that will not enable, frames lost. Time is the caller's ticks
//! (session time in virtual time), so a run with faults is deterministic.

use std::str::FromStr;

use thiserror::Error;

use crate::drive::{obj, DriveNode};
use crate::frame::Frame;
use crate::nmt::{Emergency, State as NmtState};
use crate::sdo::Address;

/// A fault to inject, at a session time where it has one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// The node stops sending its heartbeat at `at_s`.
    HeartbeatStop {
        /// When, s.
        at_s: f64,
    },
    /// The node sends an emergency with `code` at `at_s` (and goes on).
    Emergency {
        /// When, s.
        at_s: f64,
        /// Its error code.
        code: u16,
    },
    /// The drive faults (statusword bit 3, with its EMCY) at `at_s`.
    FaultBit {
        /// When, s.
        at_s: f64,
        /// The error code it reports.
        code: u16,
    },
    /// The encoder stops counting at `at_s`: position and velocity hold.
    /// The drive sees it as real drives do, from its commutation: once the
    /// motor has turned a sixth of a revolution (a Hall sector) without a
    /// count, it faults with 0x7305 (incremental encoder fault).
    FreezeEncoder {
        /// When, s.
        at_s: f64,
    },
    /// Enable operation is never obeyed.
    RefuseEnable,
    /// This share of the frames each way is lost (0 … 1).
    DropFrames {
        /// The share.
        fraction: f64,
    },
}

/// A fault written wrong.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("fault `{text}`: {what}; accepted: heartbeat-stop@T, emcy@T:CODE, fault@T[:CODE], freeze-encoder@T, refuse-enable, drop=SHARE (T in seconds, CODE like 0x2310, SHARE 0 to 1)")]
pub struct FaultError {
    /// What was given.
    pub text: String,
    /// What is wrong with it.
    pub what: String,
}

impl FromStr for Fault {
    type Err = FaultError;

    fn from_str(text: &str) -> Result<Fault, FaultError> {
        let bad = |what: &str| FaultError {
            text: text.to_string(),
            what: what.to_string(),
        };
        let time = |t: &str| -> Result<f64, FaultError> {
            match t.parse::<f64>() {
                Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
                _ => Err(bad(&format!("`{t}` is not a time in seconds (0 or more)"))),
            }
        };
        let code = |c: &str| -> Result<u16, FaultError> {
            c.strip_prefix("0x")
                .or_else(|| c.strip_prefix("0X"))
                .and_then(|h| u16::from_str_radix(h, 16).ok())
                .ok_or_else(|| {
                    bad(&format!(
                        "`{c}` is not an error code (four hex digits after 0x)"
                    ))
                })
        };
        if text == "refuse-enable" {
            return Ok(Fault::RefuseEnable);
        }
        if let Some(share) = text.strip_prefix("drop=") {
            return match share.parse::<f64>() {
                Ok(f) if (0.0..=1.0).contains(&f) => Ok(Fault::DropFrames { fraction: f }),
                _ => Err(bad(&format!("`{share}` is not a share from 0 to 1"))),
            };
        }
        let Some((name, rest)) = text.split_once('@') else {
            return Err(bad("unknown fault"));
        };
        let (at, arg) = match rest.split_once(':') {
            Some((a, c)) => (a, Some(c)),
            None => (rest, None),
        };
        let at_s = time(at)?;
        Ok(match (name, arg) {
            ("heartbeat-stop", None) => Fault::HeartbeatStop { at_s },
            ("freeze-encoder", None) => Fault::FreezeEncoder { at_s },
            ("emcy", Some(c)) => Fault::Emergency {
                at_s,
                code: code(c)?,
            },
            ("emcy", None) => {
                return Err(bad("an emergency needs its code, as in emcy@3.0:0x2310"))
            }
            ("fault", Some(c)) => Fault::FaultBit {
                at_s,
                code: code(c)?,
            },
            ("fault", None) => Fault::FaultBit { at_s, code: 0x1000 },
            ("heartbeat-stop" | "freeze-encoder", Some(_)) => {
                return Err(bad("this fault takes no code"))
            }
            _ => return Err(bad("unknown fault")),
        })
    }
}

/// A deterministic stream of numbers in [0, 1) (xorshift64*): written here
/// rather than taken from a crate so that dropped frames are the same on
/// every run with the same seed.
#[derive(Debug, Clone)]
struct Uniform(u64);

impl Uniform {
    fn next(&mut self) -> f64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        (x.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A simulated drive with its heartbeat and its injected faults.
#[derive(Debug, Clone)]
pub struct DriveSim {
    node: DriveNode,
    faults: Vec<(Fault, bool)>,
    tick: u64,
    tick_s: f64,
    heartbeat_on: bool,
    frozen: bool,
    /// The position when the encoder froze, and the counts a Hall sector
    /// spans (the plausibility window).
    frozen_at: Option<(i32, i32)>,
    sector_counts: i32,
    drop: f64,
    uniform: Uniform,
}

impl DriveSim {
    /// Node `node` ticking every `tick_s` seconds, its producer heartbeat
    /// time `heartbeat_ms` at power-on (0: none; a master sets its own,
    /// which the node then keeps), with `faults`; `seed` chooses which
    /// frames are lost.
    pub fn new(node: u8, tick_s: f64, heartbeat_ms: u16, faults: &[Fault], seed: u64) -> DriveSim {
        DriveSim::of(DriveNode::new(node), tick_s, heartbeat_ms, faults, seed)
    }

    /// The same for a simulated CiA 401 I/O node (the faults that concern
    /// a drive's power stage or encoder do not apply to it).
    pub fn io(node: u8, tick_s: f64, heartbeat_ms: u16, faults: &[Fault], seed: u64) -> DriveSim {
        DriveSim::of(DriveNode::io(node), tick_s, heartbeat_ms, faults, seed)
    }

    fn of(
        mut n: DriveNode,
        tick_s: f64,
        heartbeat_ms: u16,
        faults: &[Fault],
        seed: u64,
    ) -> DriveSim {
        n.dictionary()
            .set_number(Address::new(obj::HEARTBEAT, 0), i64::from(heartbeat_ms));
        let drop = faults
            .iter()
            .filter_map(|f| match f {
                Fault::DropFrames { fraction } => Some(*fraction),
                _ => None,
            })
            .fold(0.0, f64::max);
        n.refuse_enable(faults.contains(&Fault::RefuseEnable));
        DriveSim {
            node: n,
            faults: faults.iter().map(|f| (*f, false)).collect(),
            tick: 0,
            tick_s,
            heartbeat_on: true,
            frozen: false,
            frozen_at: None,
            sector_counts: 4096 / 6,
            drop,
            uniform: Uniform(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1),
        }
    }

    /// The node.
    pub fn node(&mut self) -> &mut DriveNode {
        &mut self.node
    }

    /// The encoder is frozen (an injected fault).
    pub fn encoder_frozen(&self) -> bool {
        self.frozen
    }

    fn lost(&mut self) -> bool {
        self.drop > 0.0 && self.uniform.next() < self.drop
    }

    /// Boot: the boot-up message.
    pub fn boot(&mut self) -> Vec<Frame> {
        let f = self.node.boot();
        self.keep(vec![f])
    }

    /// The frames that reach the bus: none of its heartbeats once they
    /// stopped (an injected fault; its boot-up message still goes), and
    /// not those the bus loses.
    fn keep(&mut self, frames: Vec<Frame>) -> Vec<Frame> {
        let own = crate::nmt::HEARTBEAT_BASE + u32::from(self.node.node());
        let on = self.heartbeat_on;
        frames
            .into_iter()
            .filter(|f| {
                on || f.id() != own
                    || NmtState::parse_heartbeat(f).is_some_and(|(_, s)| s == NmtState::BootUp)
            })
            .filter(|_| !self.lost())
            .collect()
    }

    /// Take a frame from the bus (perhaps lost on the way); the answers.
    pub fn on_frame(&mut self, frame: &Frame) -> Vec<Frame> {
        if self.lost() {
            return Vec::new();
        }
        let out = self.node.on_frame(frame);
        self.keep(out)
    }

    /// The encoder's counts per motor revolution (for the commutation
    /// check of a frozen encoder; 4096 unless set).
    pub fn set_counts_per_rev(&mut self, counts: i32) {
        self.sector_counts = (counts / 6).max(1);
    }

    /// Set the actual values the simulated device measured (position and
    /// velocity held while the encoder is frozen). Returns the EMCY of the
    /// encoder fault once the motor has turned a Hall sector past a frozen
    /// encoder.
    pub fn set_actual(&mut self, position: i32, velocity: i32, torque: i16) -> Option<Frame> {
        let at = |index| Address { index, sub: 0 };
        let od = self.node.dictionary();
        od.set_number(at(obj::TORQUE_ACTUAL), i64::from(torque));
        if !self.frozen {
            od.set_number(at(obj::POSITION_ACTUAL), i64::from(position));
            od.set_number(at(obj::VELOCITY_ACTUAL), i64::from(velocity));
            return None;
        }
        // (position when frozen, reported yet)
        let (held, reported) = *self.frozen_at.get_or_insert((position, 0));
        if reported == 0
            && (i64::from(position) - i64::from(held)).abs() >= i64::from(self.sector_counts)
        {
            self.frozen_at = Some((held, 1));
            return Some(self.node.fault(0x7305));
        }
        None
    }

    /// `elapsed_us` of the wall clock with no SYNC (a master that has gone
    /// quiet): the node's timers run — its heartbeat consumer, its event
    /// timers — and the frames they give are sent; the body behind it
    /// waits for the next SYNC.
    pub fn idle(&mut self, elapsed_us: u64) -> Vec<Frame> {
        let out = self.node.elapse(elapsed_us);
        self.keep(out)
    }

    /// One tick on: the faults due fire, and the node's timers run (its
    /// heartbeat goes out when due); the frames to send.
    pub fn tick(&mut self) -> Vec<Frame> {
        self.tick += 1;
        let t = self.tick as f64 * self.tick_s;
        let mut out = Vec::new();
        for k in 0..self.faults.len() {
            let (fault, fired) = self.faults[k];
            let at = match fault {
                Fault::HeartbeatStop { at_s }
                | Fault::Emergency { at_s, .. }
                | Fault::FaultBit { at_s, .. }
                | Fault::FreezeEncoder { at_s } => at_s,
                Fault::RefuseEnable | Fault::DropFrames { .. } => continue,
            };
            if fired || t + 1e-9 < at {
                continue;
            }
            self.faults[k].1 = true;
            match fault {
                Fault::HeartbeatStop { .. } => self.heartbeat_on = false,
                Fault::FreezeEncoder { .. } => self.frozen = true,
                Fault::Emergency { code, .. } => out.push(
                    Emergency {
                        node: self.node.node(),
                        code,
                        register: 0x01,
                        data: [0; 5],
                    }
                    .frame(),
                ),
                Fault::FaultBit { code, .. } => out.push(self.node.fault(code)),
                Fault::RefuseEnable | Fault::DropFrames { .. } => {}
            }
        }
        out.extend(self.node.elapse((self.tick_s * 1e6).round() as u64));
        self.keep(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cia402::State as PowerState;
    use crate::monitor::{Alarm, BusMonitor};

    #[test]
    fn faults_are_written_as_the_command_line_takes_them() {
        assert_eq!(
            "heartbeat-stop@2.5".parse(),
            Ok(Fault::HeartbeatStop { at_s: 2.5 })
        );
        assert_eq!(
            "emcy@3:0x2310".parse(),
            Ok(Fault::Emergency {
                at_s: 3.0,
                code: 0x2310
            })
        );
        assert_eq!(
            "fault@1.0".parse(),
            Ok(Fault::FaultBit {
                at_s: 1.0,
                code: 0x1000
            })
        );
        assert_eq!(
            "freeze-encoder@0.5".parse(),
            Ok(Fault::FreezeEncoder { at_s: 0.5 })
        );
        assert_eq!("refuse-enable".parse(), Ok(Fault::RefuseEnable));
        assert_eq!(
            "drop=0.05".parse(),
            Ok(Fault::DropFrames { fraction: 0.05 })
        );
        for (text, says) in [
            ("emcy@3", "needs its code"),
            ("emcy@3:2310", "four hex digits"),
            ("heartbeat-stop@-1", "not a time"),
            ("drop=2", "share from 0 to 1"),
            ("overheat@1", "unknown fault"),
            ("freeze-encoder@1:0x1", "takes no code"),
        ] {
            let e = text.parse::<Fault>().unwrap_err();
            assert!(e.to_string().contains(says), "{text}: {e}");
            assert!(e.to_string().contains("accepted: heartbeat-stop@T"), "{e}");
        }
    }

    #[test]
    fn a_stopped_heartbeat_is_seen_lost_and_a_fault_bit_shows_in_the_statusword() {
        let faults = [
            Fault::HeartbeatStop { at_s: 0.5 },
            Fault::FaultBit {
                at_s: 0.8,
                code: 0x2310,
            },
        ];
        let mut d = DriveSim::new(2, 0.001, 100, &faults, 1);
        d.boot();
        let mut m = BusMonitor::new();
        m.watch(2, 250, 0);
        let mut lost_at = None;
        let mut emcy = None;
        for tick in 1..=1000u64 {
            for f in d.tick() {
                if let Some(Alarm::Emergency(e)) = m.on_frame(&f, tick) {
                    emcy = Some((tick, e.code));
                }
            }
            if let Some(Alarm::HeartbeatLost { .. }) = m.check(tick) {
                lost_at.get_or_insert(tick);
            }
        }
        // The last heartbeat at 0.4 s (the one due at 0.5 s is not sent),
        // lost once 250 ticks have passed without one.
        assert_eq!(lost_at, Some(651));
        assert_eq!(emcy, Some((800, 0x2310)));
        assert_eq!(d.node().power_state(), PowerState::Fault);
    }

    #[test]
    fn a_frozen_encoder_holds_and_lost_frames_are_the_same_on_every_run() {
        let mut d = DriveSim::new(3, 0.001, 0, &[Fault::FreezeEncoder { at_s: 0.002 }], 1);
        d.set_actual(10, 1, 0);
        d.tick();
        d.tick();
        assert!(d.encoder_frozen());
        d.set_actual(20, 2, 5);
        let od = d.node().dictionary();
        assert_eq!(
            od.get_number(Address::new(obj::POSITION_ACTUAL, 0)),
            Some(10)
        );
        assert_eq!(od.get_number(Address::new(obj::TORQUE_ACTUAL, 0)), Some(5));
        let run = |seed| {
            let mut d = DriveSim::new(4, 0.001, 1, &[Fault::DropFrames { fraction: 0.3 }], seed);
            d.boot();
            (0..1000).map(|_| d.tick().len()).collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7), "deterministic");
        let kept = a.iter().sum::<usize>();
        assert!(
            (600..800).contains(&kept),
            "about 70 % of 1000 heartbeats kept: {kept}"
        );
    }
}
